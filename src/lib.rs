//! importance-cli: object importance estimation for on-road driving clips.
//!
//! Pipeline stages, one module each: `video` (decode, frame selection), `detect`,
//! `proposals` (filter, sort, normalise, pad), `preprocess` (resize, scale, pack),
//! `importance`, `model` (sessions, metadata, contract checks), `output` (JSON schema).

pub mod video;
