//! What comes out of a scored clip: the JSON record ([`json`], schema v1), pictures of the target
//! frame with its boxes ([`draw`]), those pictures as an H.264 video ([`render`]), and the tracks
//! in MOTChallenge form ([`mot`]).

pub mod draw;
pub mod json;
pub mod mot;
pub mod render;
pub mod review;
pub mod timeline;
pub mod tracks;
