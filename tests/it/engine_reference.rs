//! Our forward pass against candle-transformers' on the same tokens.
//!
//! Compared with weights dequantized to f32 on both sides (`CANDLE_DEQUANTIZE_ALL`, read by
//! candle whenever a matrix is created, so the test re-runs itself in a child process with the
//! variable set rather than changing the environment of the shared test process). With quantized
//! weights both sides quantize activations to int8, and the last-bit differences of a
//! different (equally valid) summation order flip an activation across a rounding boundary
//! now and then, which moves logits by up to ~1; with f32 weights the model is a smooth
//! function and the comparison is meaningful to 1e-4.

use candle_core::{Device, Tensor};
use retask::engine::llm::LoadOptions;
use retask::engine::{Llm, Prompt};
use retask::store::Store;

const SMOLLM2: &str = "smollm2-135m-instruct";

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn smollm2_logits_match_candle_transformers_prefill_and_decode() {
    if std::env::var_os("CANDLE_DEQUANTIZE_ALL").is_none() {
        let (_, module) = module_path!()
            .split_once("::")
            .expect("a module of the test crate");
        let name = format!("{module}::smollm2_logits_match_candle_transformers_prefill_and_decode");
        let status = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", &name, "--test-threads=1", "--nocapture"])
            .env("CANDLE_DEQUANTIZE_ALL", "1")
            .status()
            .unwrap();
        assert!(
            status.success(),
            "the f32 comparison failed in its child process ({status})"
        );
        return;
    }
    crate::support::models::configure_threads();
    let path = Store::open_default().unwrap().ensure(SMOLLM2).unwrap().path;
    let options = LoadOptions {
        dequantize: true,
        ..LoadOptions::default()
    };
    let llm = Llm::load(&path, SMOLLM2, &options).unwrap();
    let mut file = std::fs::File::open(&path).unwrap();
    let content = candle_core::quantized::gguf_file::Content::read(&mut file).unwrap();
    let mut reference = candle_transformers::models::quantized_llama::ModelWeights::from_gguf(
        content,
        &mut file,
        &Device::Cpu,
    )
    .unwrap();
    let tokens = llm
        .prompt_tokens(&Prompt::Raw(
            "Slice the onion, then fry it in butter until".into(),
        ))
        .unwrap();
    let theirs =
        |m: &mut candle_transformers::models::quantized_llama::ModelWeights, t: &[u32], pos| {
            m.forward(
                &Tensor::new(t, &Device::Cpu).unwrap().unsqueeze(0).unwrap(),
                pos,
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
        };
    let mut cache = llm.model().new_cache();
    let ours = llm.model().forward_one(&tokens, &mut cache).unwrap();
    let diff = max_abs_diff(&ours, &theirs(&mut reference, &tokens, 0));
    assert!(diff <= 1e-4, "prefill logits differ by {diff}");
    // Decode steps on top of our cache vs candle-transformers' own.
    for (pos, t) in (tokens.len()..).zip([1000u32, 2000, 3000]) {
        let ours = llm.model().forward_one(&[t], &mut cache).unwrap();
        let diff = max_abs_diff(&ours, &theirs(&mut reference, &[t], pos));
        assert!(
            diff <= 1e-4,
            "decode logits at position {pos} differ by {diff}"
        );
    }
}
