//! Writes the tiny reference models (`tests/it/support/tiny_gguf.rs`, one of every
//! architecture and quantized Llamas) into a directory, for recording llama.cpp's answers
//! with `scripts/llama-cpp-reference.py --tiny` (see `tests/fixtures/llama-cpp/README.md`).
//! Usage: cargo run --release --example tiny_gguf -- DIR
#[path = "../tests/it/support/tiny_gguf.rs"]
#[allow(dead_code)]
mod tiny_gguf;

fn main() -> anyhow::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: tiny_gguf DIR"))?;
    std::fs::create_dir_all(&dir)?;
    for spec in tiny_gguf::REFERENCE {
        let path = std::path::Path::new(&dir).join(format!("{}.gguf", spec.name));
        std::fs::write(&path, spec.build().to_bytes())?;
        println!("{}", path.display());
    }
    Ok(())
}
