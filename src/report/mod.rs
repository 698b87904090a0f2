//! What comes out of a scored clip: the JSON record ([`json`], schema v1), pictures of the target
//! frame with its boxes ([`draw`]), and those pictures as an H.264 video ([`render`]).

pub mod draw;
pub mod json;
pub mod render;
pub mod review;
pub mod timeline;
pub mod tracks;
