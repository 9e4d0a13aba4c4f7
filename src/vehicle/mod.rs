//! The vehicle side (being written).
