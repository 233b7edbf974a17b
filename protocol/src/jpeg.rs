//! JPEG stereo codec (being written)
