//! Vector stores and retrieval databases (under construction).
