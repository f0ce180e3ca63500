//! Helpers shared by the integration tests. Not every test uses every helper.
#![allow(dead_code)]

pub mod data;
pub mod embed;
pub mod models;
pub mod retrieval;
pub mod store;
