//! Compares our forward pass with candle-transformers' on the same tokens.
//! Usage: cargo run --release --example compare_logits -- MODEL.gguf "text"
//! With DEQUANTIZE=1 our side runs in f32 (set CANDLE_DEQUANTIZE_ALL=1 for candle's too).
use candle_core::{Device, Tensor};
use retask::engine::llm::{Llm, LoadOptions};
use retask::engine::Prompt;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = std::path::Path::new(&args[1]);
    let llm = Llm::load(
        path,
        "m",
        &LoadOptions {
            dequantize: std::env::var_os("DEQUANTIZE").is_some(),
            ..LoadOptions::default()
        },
    )?;
    let tokens = llm.prompt_tokens(&Prompt::Raw(args[2].clone()))?;
    println!("tokens: {tokens:?}");
    let mut cache = llm.model().new_cache();
    let ours = llm.model().forward_one(&tokens, &mut cache)?;
    let mut file = std::fs::File::open(path)?;
    let ct = candle_core::quantized::gguf_file::Content::read(&mut file)?;
    let arch = llm.info().architecture.clone();
    let input = Tensor::new(tokens.as_slice(), &Device::Cpu)?.unsqueeze(0)?;
    let theirs = match arch.as_str() {
        "gemma3" => {
            let mut m = candle_transformers::models::quantized_gemma3::ModelWeights::from_gguf(
                ct,
                &mut file,
                &Device::Cpu,
            )?;
            m.forward(&input, 0)?
        }
        _ => {
            let mut m = candle_transformers::models::quantized_llama::ModelWeights::from_gguf(
                ct,
                &mut file,
                &Device::Cpu,
            )?;
            m.forward(&input, 0)?
        }
    };
    let theirs = theirs.flatten_all()?.to_vec1::<f32>()?;
    let max_diff = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let argmax = |v: &[f32]| {
        v.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0
    };
    println!(
        "max abs diff {max_diff:e}; argmax ours {} theirs {}",
        argmax(&ours),
        argmax(&theirs)
    );
    println!(
        "next token ours: {:?}",
        llm.tokenizer().decode(&[argmax(&ours) as u32])
    );
    Ok(())
}
