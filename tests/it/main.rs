//! The integration tests, one crate (ripgrep's layout): the library, the models and the CLI
//! are linked once, and models loaded by one test are shared with the rest of the process
//! (`support::models`). Tests that run a model need it in the model store; they pull it on
//! first use.

mod support;

mod architecture;
mod bench_cli;
mod cross_cpu;
mod data_build;
mod data_files;
mod data_floor;
mod data_malformed;
mod data_pairs;
mod data_substitutions;
mod data_targets;
mod embed_model;
mod embed_reference;
mod engine_archs;
mod engine_batch;
mod engine_batch_prefix;
mod engine_gguf;
mod engine_models;
mod engine_reference;
mod engine_tokenizer;
mod eval_judge;
mod eval_run;
mod index_vector;
mod json_constrained;
mod remote_cli;
mod remote_llama_server;
mod report_browser;
mod report_run;
mod results_committed;
mod retrieval_databases;
mod retrieval_documents;
mod serve_http;
mod serve_openai;
mod store_cli;
mod store_hub;
mod store_local;
mod store_pypi;
mod transfer_executor;
mod transfer_input;
mod transfer_properties;
mod transfer_schemas;
mod transfer_stages;
mod transfer_variants;
