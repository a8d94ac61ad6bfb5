//! replay (placeholder).
