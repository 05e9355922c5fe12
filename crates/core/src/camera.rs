//! Cameras and frusta (being written by the renderer work).
