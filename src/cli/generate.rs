//! `retask generate`: chat with (or complete text from) a local model, streaming to stdout.

use super::common::{read_json_schema, ModelArgs};
use retask::engine::{GenerateOptions, GenerateRequest, Message, Prompt, SamplingOptions};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub model: ModelArgs,
    /// The user message (or, with --raw, the text to continue).
    #[arg(long, short)]
    pub prompt: String,
    /// A system message placed before the prompt.
    #[arg(long, short)]
    pub system: Option<String>,
    /// Continue the prompt as plain text instead of applying the chat template.
    #[arg(long, conflicts_with = "system")]
    pub raw: bool,
    /// Most tokens to generate.
    #[arg(long, default_value_t = 256)]
    pub max_tokens: usize,
    /// Random seed; the same seed, prompt and model give the same output.
    #[arg(long, default_value_t = SamplingOptions::default().seed)]
    pub seed: u64,
    /// Sampling temperature; 0 picks the most likely token every time.
    #[arg(long, default_value_t = SamplingOptions::default().temperature)]
    pub temperature: f32,
    /// Sample among the k most likely tokens (0: no limit).
    #[arg(long, default_value_t = SamplingOptions::default().top_k)]
    pub top_k: usize,
    /// Sample among the most likely tokens holding this probability mass.
    #[arg(long, default_value_t = SamplingOptions::default().top_p)]
    pub top_p: f32,
    /// Penalty for repeating recent tokens (1: none).
    #[arg(long, default_value_t = SamplingOptions::default().repetition_penalty)]
    pub repeat_penalty: f32,
    /// Constrain the output to a JSON document valid under this JSON Schema file ('-': stdin).
    #[arg(long)]
    pub json_schema: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let json_schema = args
        .json_schema
        .as_deref()
        .map(read_json_schema)
        .transpose()?;
    if let Some(schema) = &json_schema {
        // Refuse an unsupported schema before spending time on loading the model.
        retask::engine::json::check_supported(schema)?;
    }
    let mut llm = retask::backend::load_llm(&args.model.spec())?;
    if std::env::var_os("RETASK_VERBOSE").is_some() {
        eprintln!("[{}] {}", llm.info().name, retask::engine::simd_report());
    }
    let prompt = if args.raw {
        Prompt::Raw(args.prompt.clone())
    } else {
        let mut messages = Vec::new();
        if let Some(system) = &args.system {
            messages.push(Message::system(system.clone()));
        }
        messages.push(Message::user(args.prompt.clone()));
        Prompt::Chat(messages)
    };
    let request = GenerateRequest {
        prompt,
        options: GenerateOptions {
            max_tokens: args.max_tokens,
            sampling: SamplingOptions {
                temperature: args.temperature,
                top_k: args.top_k,
                top_p: args.top_p,
                repetition_penalty: args.repeat_penalty,
                seed: args.seed,
                ..SamplingOptions::default()
            },
            json_schema,
            ..GenerateOptions::default()
        },
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let generation = llm.generate_streaming(&request, &mut |text| {
        if let Err(e) = out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
            stop_on_closed_stdout(e);
        }
    })?;
    if let Err(e) = writeln!(out) {
        stop_on_closed_stdout(e);
    }
    if request.options.json_schema.is_some() {
        // The same completeness rule as `engine::json::generate_json`: an error unless the
        // grammar finished the document.
        retask::engine::json::parse_json_generation(&generation)?;
    }
    let s = &generation.stats;
    eprintln!(
        "[{}] prompt: {} tokens ({} reused) at {:.1} tok/s | decode: {} tokens at {:.1} tok/s | stop: {:?}",
        llm.info().name,
        s.prompt_tokens,
        s.reused_prompt_tokens,
        s.prompt_tps(),
        s.generated_tokens,
        s.decode_tps(),
        s.stop_reason
    );
    Ok(())
}

/// A reader that closed our stdout (`retask generate ... | head`) has all it wants: stop
/// quietly and successfully, as Unix tools do; any other write error is reported.
fn stop_on_closed_stdout(error: std::io::Error) -> ! {
    if error.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("error: cannot write to stdout: {error}");
    std::process::exit(1);
}
