//! The launcher (to be written).
