//! The no-LLM floor, `rule-baseline`: go through S step by step; find the objects each step
//! names (lexicon and source-scene names, whole words, longest first); keep the step when
//! every one exists in G_t (by name, or as the head of a G_t name), replace a missing object
//! by the first G_t object of the same lexicon class (class path without its last segment)
//! and rewrite the text with its name, and drop the step when a missing object has no such
//! substitute. Products of the activity (source objects `to_be_made`) are used under their
//! product ids, made by the first step that names them, as Φts's are.
//!
//! If this scores near the LLM variants, the judge or the pairs are too easy; the summary
//! says so.

use crate::data::Lexicon;
use crate::eval::text::{heads, mentions};
use crate::transfer::scene::Scene;
use crate::transfer::stages::target_sequence::product_candidates;
use crate::transfer::stages::{Decision, TargetSequence, TargetStep};

/// The lexicon class of a name: its class path without its last segment.
fn class_of<'a>(lexicon: &'a Lexicon, name: &str) -> Option<&'a str> {
    lexicon
        .class_path(name)
        .and_then(|p| p.rsplit_once('/'))
        .map(|(class, _)| class)
}

/// Replaces every whole-word, case-insensitive occurrence of `from` in `text` by `to`
/// (a plural `s` or `es` after it goes with it).
fn replace_words(text: &str, from: &str, to: &str) -> String {
    let lower = text.to_lowercase();
    let from = from.to_lowercase();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < text.len() {
        let boundary_before = i == 0 || !lower[..i].ends_with(|c: char| c.is_alphanumeric());
        if boundary_before && lower[i..].starts_with(&from) {
            let end = i + from.len();
            let rest = &lower[end..];
            let whole = rest.is_empty() || !rest.starts_with(|c: char| c.is_alphanumeric());
            let ends_at = |n: usize| !rest[n..].starts_with(|c: char| c.is_alphanumeric());
            let plural = if rest.starts_with("es") && ends_at(2) {
                2
            } else if rest.starts_with('s') && ends_at(1) {
                1
            } else {
                0
            };
            if whole || plural > 0 {
                out.push_str(to);
                i = end + plural;
                continue;
            }
        }
        let c = text[i..].chars().next().expect("in bounds");
        out.push(c);
        i += c.len_utf8();
    }
    out
}

/// The baseline's S_t for S over G → G_t.
pub fn transfer(
    sequence: &[String],
    source: &Scene,
    target: &Scene,
    lexicon: &Lexicon,
) -> TargetSequence {
    let products = product_candidates(source, target);
    let mut vocabulary: Vec<&str> = lexicon.entries.iter().map(|e| e.name.as_str()).collect();
    vocabulary.extend(source.nodes.iter().map(|n| n.name.as_str()));
    vocabulary.sort_unstable();
    vocabulary.dedup();
    let mut made: Vec<String> = Vec::new();
    let mut steps = Vec::new();
    for (i, text) in sequence.iter().enumerate() {
        let mut new_text = text.trim().to_owned();
        let mut objects: Vec<String> = Vec::new();
        let mut makes: Vec<String> = Vec::new();
        let mut modified = false;
        let mut dropped = false;
        for name in mentions(text, &vocabulary) {
            if let Some(p) = products.iter().find(|p| p.name.eq_ignore_ascii_case(name)) {
                if !made.contains(&p.id) {
                    made.push(p.id.clone());
                    makes.push(p.id.clone());
                }
                objects.push(p.id.clone());
                continue;
            }
            if let Some(node) = target.nodes.iter().find(|n| heads(name, &n.name)) {
                objects.push(node.id.clone());
                continue;
            }
            let substitute = class_of(lexicon, name).and_then(|class| {
                target
                    .nodes
                    .iter()
                    .find(|n| class_of(lexicon, &n.name) == Some(class))
            });
            match substitute {
                Some(node) => {
                    new_text = replace_words(&new_text, name, &node.name);
                    objects.push(node.id.clone());
                    modified = true;
                }
                None => {
                    dropped = true;
                    break;
                }
            }
        }
        objects.dedup();
        steps.push(if dropped {
            // The products this step would have made are made by a later one.
            made.retain(|id| !makes.contains(id));
            TargetStep {
                source: Some(i),
                decision: Decision::Drop,
                text: String::new(),
                objects: Vec::new(),
                makes: Vec::new(),
            }
        } else {
            TargetStep {
                source: Some(i),
                decision: if modified {
                    Decision::Modify
                } else {
                    Decision::Keep
                },
                text: new_text,
                objects,
                makes,
            }
        });
    }
    TargetSequence { steps }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_are_replaced_whole_and_keep_their_plural() {
        assert_eq!(
            replace_words("Slice the Steaks on the pan", "steak", "tofu"),
            "Slice the tofu on the pan"
        );
        assert_eq!(
            replace_words("Pancake in pan", "pan", "pot"),
            "Pancake in pot"
        );
    }
}
