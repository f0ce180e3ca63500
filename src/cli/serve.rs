//! `retask serve`: an OpenAI-compatible HTTP server over a local model and embedder.

use super::common::ModelArgs;
use anyhow::Context;
use retask::backend::{default_threads, load_llm, open_store};
use retask::engine::embed::BertEmbedder;
use retask::serve::{AppState, Limits};
use retask::store::ModelKind;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Serve no language model (embeddings only).
    #[arg(long)]
    pub no_model: bool,
    /// Sentence embedder for /v1/embeddings: a model-store id or a model directory.
    #[arg(long, default_value = retask::store::DEFAULT_EMBEDDER)]
    pub embedder: String,
    /// Serve no embedder (chat only).
    #[arg(long)]
    pub no_embedder: bool,
    /// Address to listen on; the default takes connections from this machine only.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port to listen on (0: any free port, printed at start).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Require `Authorization: Bearer KEY` on every /v1 request (or set RETASK_API_KEY, which
    /// keeps the key out of the process list).
    #[arg(long, env = "RETASK_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Largest `max_tokens` a request may ask for, and the default.
    #[arg(long, default_value_t = Limits::default().max_tokens)]
    pub max_tokens: usize,
    /// Longest prompt in tokens (the model's context window bounds it too).
    #[arg(long, default_value_t = Limits::default().max_prompt_tokens)]
    pub max_prompt_tokens: usize,
    /// Largest request body in bytes.
    #[arg(long, default_value_t = Limits::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Requests decoded together.
    #[arg(long, default_value_t = Limits::default().max_sequences)]
    pub parallel: usize,
    /// Requests waiting beyond those decoding; more get 429.
    #[arg(long, default_value_t = Limits::default().max_queued)]
    pub max_queued: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let llm = if args.no_model {
        None
    } else {
        Some(load_llm(&args.model.spec())?)
    };
    let embedder = if args.no_embedder {
        None
    } else {
        let store = open_store(args.model.store.home.as_deref())?;
        let model = store
            .ensure(&args.embedder)
            .with_context(|| format!("cannot get embedder `{}`", args.embedder))?;
        if model.kind != ModelKind::Embedder {
            anyhow::bail!("`{}` is a language model, not an embedder", args.embedder);
        }
        let threads = args.model.threads.threads.unwrap_or_else(default_threads);
        Some(
            BertEmbedder::load(&model.path, threads)
                .with_context(|| format!("cannot load embedder `{}`", model.id))?
                .with_model_id(model.id.clone()),
        )
    };
    let limits = Limits {
        max_body_bytes: args.max_body_bytes,
        max_prompt_tokens: args.max_prompt_tokens,
        max_tokens: args.max_tokens,
        max_sequences: args.parallel,
        max_queued: args.max_queued,
        ..Limits::default()
    };
    let app_has_no_key = args.api_key.as_deref().is_none_or(str::is_empty);
    let app = AppState::new(llm, embedder, args.api_key, limits)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async {
        let addr = format!("{}:{}", args.host, args.port);
        let listener = tokio::net::TcpListener::bind(&addr)
            .await
            .map_err(|source| retask::serve::ServeError::Bind {
                addr: addr.clone(),
                source,
            })?;
        let local = listener.local_addr()?;
        if !local.ip().is_loopback() && app_has_no_key {
            eprintln!(
                "retask serve: warning: listening on {local} without --api-key: anyone who can \
                 reach this machine can use the model"
            );
        }
        eprintln!(
            "retask serve: listening on http://{local}/v1 (models: {}){}",
            app.model_ids().join(", "),
            if local.ip().is_loopback() {
                ""
            } else {
                " — reachable from other machines"
            }
        );
        let shutdown = async {
            retask::serve::shutdown_signal().await;
            eprintln!("retask serve: shutting down; finishing the requests in flight");
        };
        retask::serve::serve(listener, app, shutdown).await?;
        eprintln!("retask serve: stopped");
        anyhow::Ok(())
    })
}
