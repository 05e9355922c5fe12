//! Transfer-function model (being written by the renderer work).
