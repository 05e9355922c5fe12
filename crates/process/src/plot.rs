//! (plot: being written)
