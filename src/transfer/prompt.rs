//! Prompts: the templates in `prompts/` (minijinja, compiled into the binary) and the order
//! in which a stage's prompt is assembled from them.
//!
//! Every prompt is a system message (`system.jinja`, the same for every call) and one user
//! message made of blocks joined by blank lines, **the blocks a pair's calls share first**:
//!
//! ```text
//! source    S and G                                     every call of the pair
//! retrieval p_rag                                       Φc, Φp of the RAG variants
//! target    the input section and G_t                   Φcp, Φtp, Φts, decomposition
//! known     C, P, P_cp, P_t as far as the stage uses them
//! stage     task, steps (with worked examples), output format
//! refine    the previous S_t and the executor's findings (Φts rewrites)
//! ```
//!
//! So the engine's prefix cache computes S, G and G_t once per pair: Φc and Φp share
//! `system + source (+ retrieval)`, everything after them shares `system + source + target`,
//! and Φcp, Φtp and the property variants' Φts share `... + C + P` too. This keeps the paper's
//! four components (task, input, step, output format), with the input section (what S, G
//! and G_t are) where G_t first appears; the core-representation prompts (Φc, Φp) omit it,
//! as the paper's do. The worked examples are from the dataset's retrieval split (records
//! b2a1b8ca "make flatbread", 8253ab0b "Cutting melon", 0a01978c "Make pancake" and
//! grp-a8ce8831 "make stew or soup"), never from an evaluation video.

use crate::engine::Message;
use minijinja::Environment;
use serde::Serialize;
use std::sync::OnceLock;

/// The templates, by file name, as compiled in.
pub const TEMPLATES: &[(&str, &str)] = &[
    ("system.jinja", include_str!("../../prompts/system.jinja")),
    ("source.jinja", include_str!("../../prompts/source.jinja")),
    (
        "retrieval.jinja",
        include_str!("../../prompts/retrieval.jinja"),
    ),
    ("target.jinja", include_str!("../../prompts/target.jinja")),
    (
        "representations.jinja",
        include_str!("../../prompts/representations.jinja"),
    ),
    (
        "core_activity.jinja",
        include_str!("../../prompts/core_activity.jinja"),
    ),
    (
        "core_property.jinja",
        include_str!("../../prompts/core_property.jinja"),
    ),
    (
        "common_property.jinja",
        include_str!("../../prompts/common_property.jinja"),
    ),
    (
        "target_property.jinja",
        include_str!("../../prompts/target_property.jinja"),
    ),
    (
        "target_sequence.jinja",
        include_str!("../../prompts/target_sequence.jinja"),
    ),
    ("refine.jinja", include_str!("../../prompts/refine.jinja")),
    (
        "decompose.jinja",
        include_str!("../../prompts/decompose.jinja"),
    ),
];

/// A template that does not render: a bug in `prompts/` (the templates are compiled in).
#[derive(Debug, Clone, thiserror::Error)]
#[error("prompt template `{template}` does not render: {message}")]
pub struct TemplateError {
    pub template: String,
    pub message: String,
}

fn environment() -> &'static Environment<'static> {
    static ENV: OnceLock<Environment<'static>> = OnceLock::new();
    ENV.get_or_init(|| {
        let mut env = Environment::new();
        // Prompts are plain text: nothing is HTML-escaped.
        env.set_auto_escape_callback(|_| minijinja::AutoEscape::None);
        env.set_undefined_behavior(minijinja::UndefinedBehavior::Strict);
        for (name, source) in TEMPLATES {
            env.add_template(name, source)
                .unwrap_or_else(|e| panic!("prompts/{name} does not parse: {e}"));
        }
        env
    })
}

/// Renders one template with `context`, trimmed.
pub fn render(template: &str, context: impl Serialize) -> Result<String, TemplateError> {
    let fail = |e: minijinja::Error| TemplateError {
        template: template.to_owned(),
        message: format!("{e:#}"),
    };
    let tmpl = environment().get_template(template).map_err(fail)?;
    Ok(tmpl.render(context).map_err(fail)?.trim().to_owned())
}

/// The system message every call shares.
pub fn system() -> Result<String, TemplateError> {
    render("system.jinja", minijinja::context! {})
}

/// A chat prompt from its blocks: the system message and one user message of `blocks`
/// (non-empty ones) joined by blank lines.
pub fn messages(system: &str, blocks: &[&str]) -> Vec<Message> {
    let user: Vec<&str> = blocks
        .iter()
        .map(|b| b.trim())
        .filter(|b| !b.is_empty())
        .collect();
    vec![Message::system(system), Message::user(user.join("\n\n"))]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_parses_and_the_system_prompt_renders() {
        for (name, _) in TEMPLATES {
            environment().get_template(name).unwrap();
        }
        assert!(system().unwrap().contains("JSON"));
    }

    #[test]
    fn a_missing_variable_is_an_error_not_silence() {
        let err = render("source.jinja", minijinja::context! { steps => "1. x" }).unwrap_err();
        assert!(err.to_string().contains("source.jinja"), "{err}");
    }
}
