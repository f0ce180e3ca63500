//! Helpers shared by the integration tests. Not every test uses every helper.
#![allow(dead_code)]

pub mod browser;
pub mod cli;
pub mod data;
pub mod embed;
pub mod http;
pub mod llama_cpp;
pub mod models;
pub mod retrieval;
pub mod store;
pub mod tiny_gguf;
