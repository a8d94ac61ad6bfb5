//! scores (placeholder).
