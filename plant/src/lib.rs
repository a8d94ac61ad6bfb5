//! plant (placeholder).
