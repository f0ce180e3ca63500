//! The Goalstep-Spatial dataset (under construction).
