//! The goal-step and spatial retrieval databases (under construction).
