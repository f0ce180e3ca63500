//! The retrieval databases of the committed dataset with the default embedder, built once per
//! test process into a temporary directory (a few seconds) and shared.

use crate::support::embed::default_embedder;
use retask::data::Dataset;
use retask::retrieval::RetrievalDatabases;
use std::sync::{Arc, OnceLock};

pub fn databases() -> &'static RetrievalDatabases {
    static DATABASES: OnceLock<RetrievalDatabases> = OnceLock::new();
    DATABASES.get_or_init(|| {
        let dataset = Dataset::load_default().expect("committed dataset");
        RetrievalDatabases::build(&dataset, Arc::new(default_embedder(2)), &mut |_| {})
            .expect("build the retrieval databases")
    })
}
