//! Compute kernels (see the processing issue). Placeholder module until the kernels land.
