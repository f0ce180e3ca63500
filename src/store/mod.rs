//! Model manifest and local model store (under construction).
