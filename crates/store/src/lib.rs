//! The catalog of named datasets (see the foundation issue).
