//! controller (placeholder).
