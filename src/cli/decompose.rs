//! `retask decompose`: a thin shell over [`retask::transfer::decompose`].

use super::common::ModelArgs;
use anyhow::{bail, Context};
use retask::transfer::stages::TargetSequence;
use retask::transfer::{decompose, TransferOptions, TransferResult, TransferTask};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The task whose target scene G_t the steps run in (see `retask transfer --task-schema`).
    #[arg(long, value_name = "FILE")]
    task: PathBuf,
    /// The steps: a text file with one step per line, a JSON array of step texts, or the
    /// `--json` output of `retask transfer` (its final S_t, with objects and products).
    #[arg(long, value_name = "FILE")]
    sequence: PathBuf,
    /// Print the plan and the executor's verdict as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    model: ModelArgs,
}

/// Reads a sequence file in any of the three forms `--sequence` accepts.
fn read_sequence(path: &Path) -> anyhow::Result<TargetSequence> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the sequence file {}", path.display()))?;
    let trimmed = text.trim_start();
    let sequence = if trimmed.starts_with('[') {
        let steps: Vec<String> = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: a JSON sequence must be an array of step texts",
                path.display()
            )
        })?;
        TargetSequence::from_texts(&steps)
    } else if trimmed.starts_with('{') {
        // One `retask transfer --json` line (the first, if several variants were printed).
        let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        let result: TransferResult = serde_json::from_str(first).with_context(|| {
            format!(
                "{}: a JSON object must be a result of `retask transfer --json`",
                path.display()
            )
        })?;
        result.target_sequence
    } else {
        let steps: Vec<String> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_owned)
            .collect();
        TargetSequence::from_texts(&steps)
    };
    if sequence.performed().next().is_none() {
        bail!("{}: the sequence has no steps", path.display());
    }
    Ok(sequence)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let task = TransferTask::load(&args.task)?;
    let sequence = read_sequence(&args.sequence)?;
    let mut llm = retask::backend::load_llm(&args.model.spec())?;
    let options = TransferOptions::default();
    let decomposition = decompose(&mut llm, &task, &sequence, &options)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "plan": decomposition.plan,
                "execution": decomposition.execution,
            })
        );
        return Ok(());
    }
    for (step, plan) in sequence.performed().zip(&decomposition.plan.steps) {
        println!("{}. {}", plan.step + 1, step.text);
        for primitive in &plan.primitives {
            println!("     {primitive}");
        }
    }
    let execution = &decomposition.execution;
    println!(
        "\nExecutor: {} ({} of {} steps executable)",
        if execution.executable {
            "executable"
        } else {
            "NOT executable"
        },
        execution.executable_steps,
        execution.steps.len()
    );
    for finding in execution.findings() {
        println!("  {}: {finding}", finding.kind.as_str());
    }
    Ok(())
}
