//! The invariants of `ARCHITECTURE.md`, checked on the source tree (in the manner of
//! rust-analyzer's tidy tests): each test names the rule and every place that breaks it.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every file under `dir` (relative to the crate root) whose name ends in one of `extensions`,
/// sorted.
fn files_under(dir: &str, extensions: &[&str]) -> Vec<PathBuf> {
    fn walk(dir: &Path, extensions: &[&str], out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, extensions, out);
            } else if extensions
                .iter()
                .any(|e| path.to_string_lossy().ends_with(e))
            {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    walk(&root().join(dir), extensions, &mut out);
    out.sort();
    out
}

fn relative(path: &Path) -> String {
    path.strip_prefix(root())
        .unwrap_or(path)
        .display()
        .to_string()
}

/// Lines of `path` outside `#[cfg(test)]` modules: unit tests may use domain examples. A test
/// module is taken to run from its `#[cfg(test)]` line to the end of the file, which is how
/// this crate writes them.
fn non_test_lines(path: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .enumerate()
        .take_while(|(_, l)| l.trim() != "#[cfg(test)]")
        .map(|(i, l)| (i + 1, l.to_owned()))
        .collect()
}

/// `(file:line: line)` for every non-test line of `files` that matches `bad`.
fn offences(files: &[PathBuf], bad: impl Fn(&str) -> bool) -> Vec<String> {
    files
        .iter()
        .flat_map(|f| {
            non_test_lines(f)
                .into_iter()
                .filter(|(_, l)| bad(l))
                .map(move |(n, l)| format!("{}:{n}: {}", relative(f), l.trim()))
        })
        .collect()
}

/// Words that name the paper's domain. The general runtime must not use them.
const DOMAIN_WORDS: &[&str] = &[
    "scene",
    "kitchen",
    "household",
    "recipe",
    "ingredient",
    "goalstep",
    "goal-step",
    "substitut",
    "cooking",
    "fridge",
    "stove",
    "ego4d",
    "action sequence",
    "inclusion ratio",
];

/// Modules of the domain the runtime must not import.
const DOMAIN_MODULES: &[&str] = &[
    "crate::data",
    "crate::retrieval",
    "crate::transfer",
    "crate::eval",
    "crate::report",
    "retask::data",
    "retask::transfer",
];

/// The general runtime: it knows nothing about scenes, actions or the paper.
const RUNTIME_DIRS: &[&str] = &["src/engine", "src/index", "src/serve", "src/remote"];

#[test]
fn the_runtime_knows_no_domain_words_and_imports_no_domain_module() {
    let files: Vec<PathBuf> = RUNTIME_DIRS
        .iter()
        .flat_map(|d| files_under(d, &[".rs"]))
        .collect();
    assert!(
        files.len() > 20,
        "the runtime's sources were not found ({} files)",
        files.len()
    );
    let found = offences(&files, |line| {
        let lower = line.to_lowercase();
        // The line that states this invariant may name what it excludes.
        let is_comment = line.trim_start().starts_with("//");
        // The line that states this invariant may name what it excludes, and docs may say
        // where the domain lives; code may not import it.
        !lower.contains("architecture invariant")
            && (DOMAIN_WORDS.iter().any(|w| lower.contains(w))
                || (!is_comment && DOMAIN_MODULES.iter().any(|m| line.contains(m))))
    });
    assert!(
        found.is_empty(),
        "the runtime (engine, index, serve, remote) must not know the domain \
         (ARCHITECTURE.md); move these into the domain or reword them:\n{}",
        found.join("\n")
    );
}

/// The library's sources: everything under `src/` but the binary (`main.rs`, `cli/`).
fn library_files() -> Vec<PathBuf> {
    files_under("src", &[".rs"])
        .into_iter()
        .filter(|f| {
            let r = relative(f);
            !r.starts_with("src/cli/") && r != "src/main.rs"
        })
        .collect()
}

#[test]
fn anyhow_lives_only_at_the_binary_edge() {
    let found = offences(&library_files(), |line| line.contains("anyhow"));
    assert!(
        found.is_empty(),
        "library modules use thiserror enums; anyhow belongs to src/cli and src/main.rs:\n{}",
        found.join("\n")
    );
}

#[test]
fn no_library_module_reaches_into_the_cli() {
    let found = offences(&library_files(), |line| {
        line.contains("cli::") || line.contains("mod cli") || line.contains("#[path")
    });
    assert!(
        found.is_empty(),
        "the CLI is a thin shell over the library, never the other way round:\n{}",
        found.join("\n")
    );
}

/// Names under which substitution knowledge and task requirements are reachable.
const JUDGING_KNOWLEDGE: &[&str] = &[
    "substitution",
    "SubstitutionKnowledge",
    "FunctionalClass",
    "requirements",
    "TaskRequirements",
    "RequiredRole",
    "unmet_roles",
    "acceptable",
    "substitutions.json",
];

/// A module renders prompts when it builds chat messages or templates.
fn renders_prompts(path: &Path) -> bool {
    let text = std::fs::read_to_string(path).unwrap();
    [
        "Message::",
        "Message {",
        "minijinja",
        "prompts/",
        "Prompt::",
    ]
    .iter()
    .any(|m| text.contains(m))
}

#[test]
fn judging_knowledge_never_reaches_a_prompt() {
    // Everything of the transfer pipeline, and any other module outside the dataset code that
    // renders prompts (an LLM judge, say), plus the prompt templates themselves.
    let modules: Vec<PathBuf> = files_under("src", &[".rs"])
        .into_iter()
        .filter(|f| {
            let r = relative(f);
            !r.starts_with("src/data/")
                && !r.starts_with("src/cli/")
                && !r.starts_with("src/engine/")
                && (r.starts_with("src/transfer/") || renders_prompts(f))
        })
        .collect();
    let templates = files_under("prompts", &[".jinja", ".j2", ".txt", ".md"]);
    let mentions = |line: &str| JUDGING_KNOWLEDGE.iter().any(|k| line.contains(k));
    let mut found = offences(&modules, |line| {
        // Doc comments may say that the knowledge is kept out.
        !line.trim_start().starts_with("//") && mentions(line)
    });
    found.extend(offences(&templates, |line| {
        let lower = line.to_lowercase();
        !lower.contains("never") && mentions(&lower)
    }));
    assert!(
        found.is_empty(),
        "substitution knowledge and task requirements are for judging and feasibility only; \
         a prompt-rendering module or template uses them:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_invariant_checks_see_what_they_police() {
    // Guards against the tests above passing vacuously after a move or rename.
    assert!(non_test_lines(&root().join("src/engine/llm.rs"))
        .iter()
        .any(|(_, l)| l.contains("pub trait TextGenerator")));
    let data_files = files_under("src/data", &[".rs"]);
    let uses_knowledge = offences(&data_files, |l| l.contains("SubstitutionKnowledge"));
    assert!(
        !uses_knowledge.is_empty(),
        "the judging-knowledge names no longer occur in src/data; update JUDGING_KNOWLEDGE"
    );
    let runtime_words = offences(&files_under("src/data", &[".rs"]), |l| {
        l.to_lowercase().contains("scene")
    });
    assert!(
        !runtime_words.is_empty(),
        "the domain word list matches nothing at all"
    );
}
