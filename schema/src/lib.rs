//! schema (placeholder).
