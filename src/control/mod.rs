//! `control` (being written).
