//! hydraulics (placeholder).
