//! Sentence-embedding throughput: retask's BERT embedder against sentence-transformers
//! (PyTorch, CPU) on the same machine in the same run, plus candle-transformers' stock
//! `BertModel` as the starting point, and a breakdown of where the time goes.
//!
//! Workload: ~5-word GoalStep step descriptions (what the retrieval queries look like), batches
//! of 1, 8, 32 and 128, on 1 and 2 threads.
//!
//!     cargo bench --bench embed
//!
//! The sentence-transformers column needs a Python with `sentence-transformers` (set
//! RETASK_BENCH_PYTHON, default `python3`); without one it is left out. Timings are noisy when
//! other processes share the cores: the load average is printed with the results.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use retask::engine::embed::{BertEmbedder, Embedder};
use retask::store::{Store, DEFAULT_EMBEDDER};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const BATCHES: [usize; 4] = [1, 8, 32, 128];
const THREADS: [usize; 2] = [1, 2];
/// Minimum measured time per point.
const MEASURE: Duration = Duration::from_secs(2);

fn main() {
    let model_dir = Store::open_default()
        .and_then(|store| store.ensure(DEFAULT_EMBEDDER))
        .expect("get the default embedder from the model store")
        .path;
    let sentences = step_descriptions(5);
    println!(
        "{} distinct 5-word GoalStep step descriptions, e.g. {:?}",
        sentences.len(),
        &sentences[..3]
    );
    println!("load average before: {}", load_average());

    let mut ours = BTreeMap::new();
    for threads in THREADS {
        let embedder = BertEmbedder::load(&model_dir, threads).expect("load the embedder");
        for batch in BATCHES {
            let texts = batch_of(&sentences, batch);
            ours.insert(
                (threads, batch),
                rate(batch, || drop(embedder.embed(&texts).unwrap())),
            );
        }
        if threads == 1 {
            breakdown(&embedder, &batch_of(&sentences, 32));
        }
    }
    let stock: BTreeMap<usize, f64> = THREADS
        .iter()
        .map(|&threads| {
            (
                threads,
                stock_candle_rate(&model_dir, &batch_of(&sentences, 32), threads),
            )
        })
        .collect();
    let reference = sentence_transformers_rates(&model_dir, &sentences);

    println!("\nsentences/s (load average after: {})", load_average());
    println!("| batch | threads | retask | sentence-transformers | ratio |");
    println!("|---:|---:|---:|---:|---:|");
    for batch in BATCHES {
        for threads in THREADS {
            let ours = ours[&(threads, batch)];
            match reference.get(&(threads, batch)) {
                Some(theirs) => println!(
                    "| {batch} | {threads} | {ours:.0} | {theirs:.0} | {:.2}x |",
                    ours / theirs
                ),
                None => println!("| {batch} | {threads} | {ours:.0} | n/a | |"),
            }
        }
    }
    for (threads, rate) in stock {
        println!("candle-transformers BertModel (padded, stock ops), batch 32, {threads} thread(s): {rate:.0} sentences/s");
    }
}

/// Distinct step descriptions of exactly `words` words from the GoalStep annotations the
/// repository carries (`data/sources/`).
fn step_descriptions(words: usize) -> Vec<String> {
    let path =
        retask::data::layout::Layout::new(retask::data::Dataset::default_dir()).goalstep_source();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let json: serde_json::Value = serde_json::from_str(&text).expect("goalstep_valid.json is JSON");
    fn walk(segments: &serde_json::Value, out: &mut Vec<String>) {
        for segment in segments.as_array().into_iter().flatten() {
            if let Some(description) = segment["step_description"].as_str() {
                out.push(description.trim().to_owned());
            }
            walk(&segment["segments"], out);
        }
    }
    let mut all = Vec::new();
    for video in json["videos"].as_array().expect("a `videos` array") {
        walk(&video["segments"], &mut all);
    }
    let mut chosen: Vec<String> = all
        .into_iter()
        .filter(|s| s.split_whitespace().count() == words)
        .collect();
    chosen.sort();
    chosen.dedup();
    chosen
}

fn batch_of(sentences: &[String], batch: usize) -> Vec<&str> {
    sentences
        .iter()
        .cycle()
        .take(batch)
        .map(String::as_str)
        .collect()
}

/// Items per second of `run`, which handles `items` per call, after two warm-up calls.
fn rate(items: usize, mut run: impl FnMut()) -> f64 {
    run();
    run();
    let (start, mut calls) = (Instant::now(), 0usize);
    while calls < 3 || start.elapsed() < MEASURE {
        run();
        calls += 1;
    }
    (calls * items) as f64 / start.elapsed().as_secs_f64()
}

/// Where one batch's time goes: tokenisation vs the encoder.
fn breakdown(embedder: &BertEmbedder, texts: &[&str]) {
    let per_call = |calls_per_s: f64| 1e3 / calls_per_s;
    let tokenize = rate(1, || drop(embedder.tokenize(texts).unwrap()));
    let (ids, _) = embedder.tokenize(texts).unwrap();
    let encode = rate(1, || drop(embedder.embed_tokens(&ids).unwrap()));
    let tokens: usize = ids.iter().map(Vec::len).sum();
    println!(
        "batch {} on 1 thread: {tokens} tokens (no padding); tokenise {:.2} ms, encoder + pooling {:.2} ms",
        texts.len(),
        per_call(tokenize),
        per_call(encode)
    );
}

/// candle-transformers' BertModel with a padded batch and mean pooling, as shipped.
fn stock_candle_rate(dir: &Path, texts: &[&str], threads: usize) -> f64 {
    let config: candle_transformers::models::bert::Config =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    // SAFETY: the model files are not modified while the benchmark runs.
    let vb = unsafe {
        VarBuilder::from_mmaped_safetensors(
            &[dir.join("model.safetensors")],
            DType::F32,
            &Device::Cpu,
        )
    }
    .unwrap();
    let model = candle_transformers::models::bert::BertModel::load(vb, &config).unwrap();
    let mut tokenizer = tokenizers::Tokenizer::from_file(dir.join("tokenizer.json")).unwrap();
    tokenizer.with_padding(Some(tokenizers::PaddingParams::default()));
    tokenizer.with_truncation(None).unwrap();
    // candle sizes its gemm threading from RAYON_NUM_THREADS; a pool of that size bounds the rest.
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        rate(texts.len(), || {
            let encodings = tokenizer.encode_batch(texts.to_vec(), true).unwrap();
            let rows = |f: fn(&tokenizers::Encoding) -> &[u32]| {
                Tensor::new(
                    encodings.iter().map(|e| f(e).to_vec()).collect::<Vec<_>>(),
                    &Device::Cpu,
                )
                .unwrap()
            };
            let (ids, mask) = (rows(|e| e.get_ids()), rows(|e| e.get_attention_mask()));
            let states = model
                .forward(&ids, &ids.zeros_like().unwrap(), Some(&mask))
                .unwrap();
            let mask = mask.to_dtype(DType::F32).unwrap().unsqueeze(2).unwrap();
            let pooled = states
                .broadcast_mul(&mask)
                .unwrap()
                .sum(1)
                .unwrap()
                .broadcast_div(&mask.sum(1).unwrap())
                .unwrap();
            drop(pooled.to_vec2::<f32>().unwrap());
        })
    })
}

/// sentences/s of sentence-transformers by (threads, batch), from
/// `scripts/embed_reference.py bench`; empty when Python or the package is missing.
fn sentence_transformers_rates(dir: &Path, sentences: &[String]) -> BTreeMap<(usize, usize), f64> {
    let python = std::env::var("RETASK_BENCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let list = std::env::temp_dir().join(format!("retask-embed-bench-{}.txt", std::process::id()));
    std::fs::write(&list, sentences.join("\n")).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/embed_reference.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg("bench")
        .arg(dir)
        .arg("--sentences")
        .arg(&list)
        .arg("--batch")
        .args(BATCHES.map(|b| b.to_string()))
        .arg("--threads")
        .args(THREADS.map(|t| t.to_string()))
        .output();
    let _ = std::fs::remove_file(&list);
    let output = match output {
        Ok(output) if output.status.success() => output,
        Ok(output) => {
            let stderr = String::from_utf8_lossy(&output.stderr);
            println!(
                "sentence-transformers not measured ({python}): {}",
                stderr.lines().last().unwrap_or("")
            );
            return BTreeMap::new();
        }
        Err(err) => {
            println!("sentence-transformers not measured: cannot run {python}: {err}");
            return BTreeMap::new();
        }
    };
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
        .filter_map(|v| {
            Some((
                (
                    v["threads"].as_u64()? as usize,
                    v["batch"].as_u64()? as usize,
                ),
                v["sentences_per_s"].as_f64()?,
            ))
        })
        .collect()
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}
