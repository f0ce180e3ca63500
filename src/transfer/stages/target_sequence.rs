//! Φts: the target sequence S_t — the source steps gone through in order, each kept, modified
//! or dropped, every target step with a short text and the ids of the target objects it uses.
//!
//! The schema makes the paper's "iterate over each step of the original sequence" literal: a
//! `prefixItems` entry per source step whose step number is a const (forced), so the model
//! only decides. Per entry, three branches:
//!
//! - `keep`: the text is the source step's text as a const (forced, not decoded), objects
//!   chosen;
//! - `modify`: a new short text and objects;
//! - `drop`: nothing else.
//!
//! Up to [`MAX_ADDED`] `add` entries may follow, each naming the source step it comes after.
//! Object ids are an enum of G_t's ids plus the products the activity can make, so "uses only
//! available objects" holds by construction.
//!
//! # Products made during the activity
//!
//! Things the source activity makes (source objects whose initial state is `to_be_made`:
//! dough, batter, the sandwich) are offered to Φts as products with ids `made:<source id>`,
//! which no scene object has (a `_2`, `_3`, ... suffix is added in the odd case one does). A
//! product does not exist in G_t; **the first target step that uses a product makes it**
//! ([`TargetStep::makes`]), and later steps use it like a scene object. So no step can use a
//! product before it is made, and a product is always distinguishable from scene objects by
//! its id and by [`TargetStep::makes`]. Decomposition hands this to the executor as the
//! step's `makes` list.

use crate::engine::json::{restrict_enum, schema_of, set_const, set_item_bounds};
use crate::transfer::render::one_line;
use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// What happened to a source step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    // The step is done as in the source, with the same words.
    Keep,
    // The step is done differently (other objects, other words).
    Modify,
    // The step is left out.
    Drop,
    // A step the target needs that the source did not have.
    Add,
}

impl Decision {
    pub fn as_str(self) -> &'static str {
        match self {
            Decision::Keep => "keep",
            Decision::Modify => "modify",
            Decision::Drop => "drop",
            Decision::Add => "add",
        }
    }
}

/// One entry of Φts's answer, as the model writes it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetStepDoc {
    /// The source step's number (from 1); for an added step, the number of the source step it
    /// comes after (0: before the first).
    pub step: usize,
    pub decision: Decision,
    /// The target step in a few words; absent for a dropped step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Ids of the target objects (or products) the step uses.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub objects: Vec<String>,
}

/// Φts's answer as the model writes it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetSequenceDoc {
    pub steps: Vec<TargetStepDoc>,
}

/// One step of S_t.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TargetStep {
    /// Index into S (from 0) of the source step this comes from; `None` for an added step.
    pub source: Option<usize>,
    pub decision: Decision,
    /// The target step; empty for a dropped step.
    pub text: String,
    /// Ids of the target objects and products the step uses.
    pub objects: Vec<String>,
    /// Products this step makes: the products it is the first step to use.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub makes: Vec<String>,
}

/// The target sequence S_t: every source step in order (dropped ones included, so the
/// correspondence is visible), added steps after the step they follow.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TargetSequence {
    pub steps: Vec<TargetStep>,
}

impl TargetSequence {
    /// The steps the robot performs (all but the dropped ones), in order: S_t proper.
    pub fn performed(&self) -> impl Iterator<Item = &TargetStep> {
        self.steps.iter().filter(|s| s.decision != Decision::Drop)
    }

    /// The performed steps as numbered lines with their objects, e.g.
    /// `2. Fry the steak in the pot [steak, pot, stove]`: how later prompts show S_t.
    pub fn listing(&self) -> String {
        self.performed()
            .enumerate()
            .map(|(i, s)| {
                if s.objects.is_empty() {
                    format!("{}. {}", i + 1, s.text)
                } else {
                    format!("{}. {} [{}]", i + 1, s.text, s.objects.join(", "))
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// A sequence given as plain step texts (e.g. by hand, for `retask decompose`): every
    /// step kept, objects unknown.
    pub fn from_texts(steps: &[String]) -> TargetSequence {
        TargetSequence {
            steps: steps
                .iter()
                .enumerate()
                .map(|(i, text)| TargetStep {
                    source: Some(i),
                    decision: Decision::Keep,
                    text: one_line(text),
                    objects: Vec::new(),
                    makes: Vec::new(),
                })
                .collect(),
        }
    }
}

/// A product the activity can make (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ProductCandidate {
    /// `made:<source id>`, unique against the target scene's ids.
    pub id: String,
    /// The source object's name ("dough").
    pub name: String,
}

/// The initial state of a source object the activity makes.
const TO_BE_MADE: &str = "to_be_made";

/// The products Φts may use: the source scene's objects whose initial state is `to_be_made`.
pub fn product_candidates(source: &Scene, target: &Scene) -> Vec<ProductCandidate> {
    let mut out: Vec<ProductCandidate> = Vec::new();
    for node in &source.nodes {
        if node.initial_state.as_deref().map(str::trim) != Some(TO_BE_MADE) {
            continue;
        }
        let base = format!("made:{}", node.id);
        let mut id = base.clone();
        let mut n = 2;
        while target.node(&id).is_some() || out.iter().any(|p| p.id == id) {
            id = format!("{base}_{n}");
            n += 1;
        }
        out.push(ProductCandidate {
            id,
            name: node.name.trim().to_owned(),
        });
    }
    out
}

/// Most steps Φts may add.
pub const MAX_ADDED: usize = 2;
/// Most objects per target step.
pub const MAX_OBJECTS: usize = 4;
/// Longest target step text, in characters.
pub const MAX_TEXT_LEN: usize = 96;

/// Φts's schema for source steps `source` and usable object ids `ids` (G_t's ids, then the
/// products' ids).
pub fn schema(source: &[String], ids: &[String]) -> Value {
    let mut schema = schema_of::<TargetSequenceDoc>();
    let base = super::definition(&schema, "TargetStepDoc");
    let objects = || {
        let mut objects = json!({"type": "array", "items": {"type": "string"}});
        if restrict_enum(&mut objects, "/items", ids.iter().cloned()).is_ok() {
            set_item_bounds(&mut objects, "", Some(1), Some(MAX_OBJECTS)).expect("bounds");
        } else {
            // No ids at all (a task that failed validation): no object can be named.
            set_item_bounds(&mut objects, "", Some(0), Some(0)).expect("bounds");
        }
        objects
    };
    let branch = |step: Value, decision: Decision, text: Option<Value>, with_objects: bool| {
        let mut entry = base.clone();
        entry["properties"]["step"] = step;
        set_const(&mut entry, "/properties/decision", decision.as_str()).expect("decision");
        let properties = entry["properties"].as_object_mut().expect("properties");
        match text {
            Some(text) => {
                properties.insert("text".into(), text);
            }
            None => {
                properties.remove("text");
            }
        }
        if with_objects {
            properties.insert("objects".into(), objects());
        } else {
            properties.remove("objects");
        }
        let required: Vec<&str> = ["step", "decision", "text", "objects"]
            .into_iter()
            .filter(|k| properties.contains_key(*k))
            .collect();
        entry["required"] = json!(required);
        entry
    };
    let free_text = || super::short_text(3, MAX_TEXT_LEN);
    let per_step: Vec<Value> = source
        .iter()
        .enumerate()
        .map(|(i, text)| {
            let number = json!({"type": "integer", "const": i + 1});
            json!({"anyOf": [
                branch(number.clone(), Decision::Keep, Some(json!({"const": one_line(text)})), true),
                branch(number.clone(), Decision::Modify, Some(free_text()), true),
                branch(number, Decision::Drop, None, false),
            ]})
        })
        .collect();
    let after = json!({"type": "integer", "minimum": 0, "maximum": source.len()});
    let added = branch(after, Decision::Add, Some(free_text()), true);
    let steps = super::node(&mut schema, "/properties/steps");
    steps["prefixItems"] = Value::Array(per_step);
    steps["items"] = added;
    set_item_bounds(
        &mut schema,
        "/properties/steps",
        Some(source.len()),
        Some(source.len() + MAX_ADDED),
    )
    .expect("steps array");
    schema
}

/// An upper bound on the tokens of a Φts answer for `source_steps` steps.
pub fn max_tokens(source_steps: usize) -> usize {
    // Per entry: number, decision and separators (~12), text (<= MAX_TEXT_LEN chars, ~30
    // tokens typical, budgeted at 48), objects (~6 each).
    32 + (source_steps + MAX_ADDED) * (12 + 48 + 6 * MAX_OBJECTS)
}

/// A Φts answer that does not fit S (only possible if the grammar was bypassed).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the target sequence does not follow S: {0}")]
pub struct SequenceMismatch(pub String);

/// Turns Φts's answer into S_t: source steps in order, added steps after the step they
/// follow, and each product made by the first step that uses it.
pub fn from_doc(
    doc: TargetSequenceDoc,
    source: &[String],
    products: &[ProductCandidate],
) -> Result<TargetSequence, SequenceMismatch> {
    let n = source.len();
    if doc.steps.len() < n {
        return Err(SequenceMismatch(format!(
            "{} entries for {n} source steps",
            doc.steps.len()
        )));
    }
    let mut rest = doc.steps.into_iter();
    let per_source: Vec<TargetStepDoc> = rest.by_ref().take(n).collect();
    let mut added: Vec<TargetStepDoc> = rest.collect();
    for (i, entry) in per_source.iter().enumerate() {
        if entry.step != i + 1 || entry.decision == Decision::Add {
            return Err(SequenceMismatch(format!(
                "entry {} is `{}` for step {}",
                i + 1,
                entry.decision.as_str(),
                entry.step
            )));
        }
    }
    if let Some(bad) = added
        .iter()
        .find(|a| a.decision != Decision::Add || a.step > n)
    {
        return Err(SequenceMismatch(format!(
            "an extra entry must add a step after step 0..{n}, got `{}` after {}",
            bad.decision.as_str(),
            bad.step
        )));
    }
    // Stable: several steps added after the same source step keep their order.
    added.sort_by_key(|a| a.step);
    let mut added = added.into_iter().peekable();
    let mut steps = Vec::new();
    let convert = |doc: TargetStepDoc, source_index: Option<usize>| TargetStep {
        source: source_index,
        decision: doc.decision,
        text: doc.text.map(|t| one_line(&t)).unwrap_or_default(),
        // The grammar cannot say "distinct" (no `uniqueItems`); a repeat says nothing new.
        objects: doc
            .objects
            .iter()
            .enumerate()
            .filter(|(i, id)| !doc.objects[..*i].contains(id))
            .map(|(_, id)| id.clone())
            .collect(),
        makes: Vec::new(),
    };
    while let Some(a) = added.next_if(|a| a.step == 0) {
        steps.push(convert(a, None));
    }
    for (i, entry) in per_source.into_iter().enumerate() {
        steps.push(convert(entry, Some(i)));
        while let Some(a) = added.next_if(|a| a.step == i + 1) {
            steps.push(convert(a, None));
        }
    }
    let mut made: Vec<&str> = Vec::new();
    for step in &mut steps {
        if step.decision == Decision::Drop {
            continue;
        }
        for id in &step.objects {
            if products.iter().any(|p| &p.id == id) && !made.contains(&id.as_str()) {
                step.makes.push(id.clone());
            }
        }
        made.extend(
            products
                .iter()
                .filter(|p| step.makes.contains(&p.id))
                .map(|p| p.id.as_str()),
        );
    }
    Ok(TargetSequence { steps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::scene::SceneNode;

    fn node(id: &str, state: Option<&str>) -> SceneNode {
        SceneNode {
            id: id.into(),
            name: id.replace('_', " "),
            category: None,
            initial_state: state.map(Into::into),
            final_state: None,
        }
    }

    #[test]
    fn each_source_step_gets_a_forced_number_and_three_branches() {
        let source = vec![
            "Fry the steak in the pan".to_owned(),
            "Add pepper".to_owned(),
        ];
        let ids = vec!["steak".to_owned(), "pot".to_owned()];
        let schema = schema(&source, &ids);
        crate::engine::json::check_supported(&schema).unwrap();
        let steps = &schema["properties"]["steps"];
        assert_eq!(steps["minItems"], 2);
        assert_eq!(steps["maxItems"], 2 + MAX_ADDED);
        let first = steps["prefixItems"][0]["anyOf"].as_array().unwrap();
        assert_eq!(first.len(), 3);
        assert_eq!(first[0]["properties"]["step"]["const"], 1);
        assert_eq!(first[0]["properties"]["decision"]["const"], "keep");
        assert_eq!(
            first[0]["properties"]["text"]["const"],
            "Fry the steak in the pan"
        );
        assert_eq!(
            first[1]["properties"]["objects"]["items"]["enum"],
            json!(["steak", "pot"])
        );
        assert!(first[2]["properties"].get("objects").is_none());
        assert_eq!(first[2]["required"], json!(["step", "decision"]));
        assert_eq!(steps["items"]["properties"]["decision"]["const"], "add");
    }

    #[test]
    fn added_steps_are_placed_and_products_made_by_their_first_use() {
        let source = vec!["Mix dough".to_owned(), "Bake it".to_owned()];
        let g = Scene {
            nodes: vec![node("dough", Some("to_be_made")), node("bowl", None)],
            edges: vec![],
        };
        let g_t = Scene {
            nodes: vec![node("made:dough", None), node("oven", Some("off"))],
            edges: vec![],
        };
        let products = product_candidates(&g, &g_t);
        assert_eq!(products[0].id, "made:dough_2");
        let doc: TargetSequenceDoc = serde_json::from_value(json!({"steps": [
            {"step": 1, "decision": "modify", "text": "Mix the dough", "objects": ["made:dough_2"]},
            {"step": 2, "decision": "keep", "text": "Bake it", "objects": ["made:dough_2", "oven"]},
            {"step": 1, "decision": "add", "text": "Switch on the oven", "objects": ["oven"]},
            {"step": 0, "decision": "add", "text": "Wash hands", "objects": ["oven"]},
        ]}))
        .unwrap();
        let s_t = from_doc(doc, &source, &products).unwrap();
        let texts: Vec<&str> = s_t.steps.iter().map(|s| s.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "Wash hands",
                "Mix the dough",
                "Switch on the oven",
                "Bake it"
            ]
        );
        assert_eq!(s_t.steps[1].makes, ["made:dough_2"]);
        assert!(s_t.steps[3].makes.is_empty());
        assert_eq!(s_t.steps[2].source, None);
        assert_eq!(s_t.steps[3].source, Some(1));
    }
}
