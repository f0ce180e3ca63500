//! How the pipeline writes S, G and G_t into prompts: compact, in the same words for every
//! stage, so that every call of a pair begins with byte-identical text (the engine's prefix
//! cache then computes it once).
//!
//! A scene is written grouped by place, one line per object that holds others, objects
//! without a place on the last line:
//!
//! ```text
//! in cabinet (closed): frying_pan, bowl, salt (packaged)
//! in fridge (on): steak (raw), milk (fresh)
//! on counter: cutting_board, knife
//! not placed: cabinet (closed), fridge (on), counter, stove (off)
//! ```
//!
//! Each object appears exactly once as an item, with its initial state in parentheses when
//! it has one, except the state `clean`, which nearly every tool has and which says nothing
//! (it costs ~2 tokens per object, 10-15 % of a dataset scene). Objects are named by id; an
//! id that is not simply its name (`obj-17` for "frying pan") is followed by the name in
//! quotes, `obj-17 "frying pan"`. `jar holds salt` is written as `salt` in `jar`.

use crate::data::scene::Relation;
use crate::transfer::scene::{Scene, SceneNode};
use std::collections::BTreeMap;
use std::fmt::Write;

/// The state left out of scene listings (see the module docs).
const UNREMARKABLE_STATE: &str = "clean";

/// The label of an object in a listing: its id, plus its name when the id does not say it.
pub fn object_label(node: &SceneNode) -> String {
    if id_says_name(&node.id, &node.name) {
        node.id.clone()
    } else {
        format!("{} \"{}\"", node.id, node.name.trim())
    }
}

/// True when an id is its name written as an identifier (`frying_pan` for "frying pan",
/// `Pan` for "pan"), so the name need not be repeated.
fn id_says_name(id: &str, name: &str) -> bool {
    let normalise = |s: &str| {
        s.trim()
            .to_lowercase()
            .replace(['_', '-'], " ")
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    };
    normalise(id) == normalise(name)
}

fn item(node: &SceneNode) -> String {
    let mut label = object_label(node);
    if let Some(state) = node.initial_state.as_deref().map(str::trim) {
        if !state.is_empty() && state != UNREMARKABLE_STATE {
            let _ = write!(label, " ({})", state.replace('_', " "));
        }
    }
    label
}

/// The objects placed on or in one carrier, for [`scene_listing`].
type Group<'a> = (usize, &'static str, Vec<&'a SceneNode>);

/// The scene as lines grouped by place (see the module docs). Deterministic: carriers in
/// order of their first placed object, items in node order.
pub fn scene_listing(scene: &Scene) -> String {
    // carrier id -> (order of first appearance, relation word, placed nodes in node order)
    let mut groups: BTreeMap<&str, Group> = BTreeMap::new();
    let mut unplaced = Vec::new();
    for (order, node) in scene.nodes.iter().enumerate() {
        match scene.placement_of(&node.id) {
            Some(edge) => {
                let word = match edge.relation {
                    Relation::On => "on",
                    Relation::In | Relation::Holds => "in",
                };
                let entry = groups
                    .entry(edge.carrier())
                    .or_insert((order, word, Vec::new()));
                entry.2.push(node);
            }
            None => unplaced.push(node),
        }
    }
    let mut groups: Vec<(&str, Group)> = groups.into_iter().collect();
    groups.sort_by_key(|(_, (order, _, _))| *order);
    let mut out = String::new();
    for (carrier, (_, word, items)) in groups {
        let carrier_label = scene
            .node(carrier)
            .map(item)
            .unwrap_or_else(|| carrier.to_owned());
        let items: Vec<String> = items.into_iter().map(item).collect();
        let _ = writeln!(out, "{word} {carrier_label}: {}", items.join(", "));
    }
    if !unplaced.is_empty() {
        let items: Vec<String> = unplaced.into_iter().map(item).collect();
        let _ = writeln!(out, "not placed: {}", items.join(", "));
    }
    out.trim_end().to_owned()
}

/// An action sequence as numbered lines (`1. Clean potatoes`).
pub fn numbered(steps: &[String]) -> String {
    steps
        .iter()
        .enumerate()
        .map(|(i, s)| format!("{}. {}", i + 1, one_line(s)))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Text on one line with runs of whitespace collapsed (a step with a newline would break the
/// numbered listing).
pub fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The words a core activity's noun may be, from the object names of a scene: every name in
/// lower case and every word of a name with at least three letters, first-seen order,
/// without repeats. `frying pan` gives `frying pan`, `frying`, `pan`.
pub fn name_words(scene: &Scene) -> Vec<String> {
    let mut words: Vec<String> = Vec::new();
    let mut push = |w: String| {
        if !w.is_empty() && !words.contains(&w) {
            words.push(w);
        }
    };
    for node in &scene.nodes {
        let name = one_line(&node.name.to_lowercase());
        push(name.clone());
        for word in name.split(|c: char| !c.is_alphanumeric()) {
            if word.chars().filter(|c| c.is_alphabetic()).count() >= 3 {
                push(word.to_owned());
            }
        }
    }
    words
}

/// The distinct object names of a scene (trimmed, lower case), first-seen order: what an
/// object-valued core property may name.
pub fn object_names(scene: &Scene) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for node in &scene.nodes {
        let name = one_line(&node.name.to_lowercase());
        if !name.is_empty() && !names.contains(&name) {
            names.push(name);
        }
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::scene::Edge;

    fn node(id: &str, name: &str, state: Option<&str>) -> SceneNode {
        SceneNode {
            id: id.into(),
            name: name.into(),
            category: None,
            initial_state: state.map(Into::into),
            final_state: None,
        }
    }

    fn edge(from: &str, relation: Relation, to: &str) -> Edge {
        Edge {
            from: from.into(),
            relation,
            to: to.into(),
        }
    }

    #[test]
    fn scenes_are_grouped_by_place_with_states_and_odd_ids_named() {
        let scene = Scene {
            nodes: vec![
                node("frying_pan", "frying pan", Some("clean")),
                node("salt", "salt", Some("packaged")),
                node("jar", "jar", None),
                node("obj-7", "stove", Some("off")),
                node("cabinet", "cabinet", Some("closed")),
            ],
            edges: vec![
                edge("frying_pan", Relation::In, "cabinet"),
                edge("jar", Relation::Holds, "salt"),
                edge("jar", Relation::In, "cabinet"),
            ],
        };
        assert_eq!(
            scene_listing(&scene),
            "in cabinet (closed): frying_pan, jar\n\
             in jar: salt (packaged)\n\
             not placed: obj-7 \"stove\" (off), cabinet (closed)"
        );
    }

    #[test]
    fn noun_words_are_names_and_their_words() {
        let scene = Scene {
            nodes: vec![
                node("a", "Frying pan", None),
                node("b", "pan", None),
                node("c", "ox", None),
            ],
            edges: vec![],
        };
        assert_eq!(name_words(&scene), ["frying pan", "frying", "pan", "ox"]);
        assert_eq!(object_names(&scene), ["frying pan", "pan", "ox"]);
    }

    #[test]
    fn steps_are_numbered_on_one_line_each() {
        let steps = vec!["Heat  the pan".to_owned(), "fry\nthe egg".to_owned()];
        assert_eq!(numbered(&steps), "1. Heat the pan\n2. fry the egg");
    }
}
