//! Decomposition: each performed step of S_t turned into the four primitives of
//! [`crate::transfer::plan`] (`move`, `take`, `drop`, `interact`), the paper's Mistral-7B step
//! done here under a grammar: one `prefixItems` entry per step with its number forced, and
//! the primitives' schema from the plan types with its one `ObjectId` definition narrowed to
//! G_t's ids and the products' ids (the names of primitives, relations and actions are enums
//! already). The answer becomes a [`Plan`] whose steps carry S_t's descriptions and the
//! products each step makes, ready for the executor.

use super::target_sequence::{ProductCandidate, TargetSequence};
use crate::engine::json::{restrict_enum, schema_of};
use crate::transfer::plan::{ObjectId, Plan, Primitive, Product, StepPlan};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// One step's primitives, as the model writes them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DecomposedStepDoc {
    /// The step's number in S_t (from 1).
    pub step: usize,
    pub primitives: Vec<Primitive>,
}

/// The decomposition of a whole S_t, as the model writes it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DecompositionDoc {
    pub steps: Vec<DecomposedStepDoc>,
}

/// Most primitives per step.
pub const MAX_PRIMITIVES: usize = 8;

/// The decomposition schema for `steps` performed steps over object ids `ids`.
pub fn schema(steps: usize, ids: &[String]) -> Value {
    let mut schema = schema_of::<DecompositionDoc>();
    if restrict_enum(&mut schema, "/$defs/ObjectId", ids.iter().cloned()).is_err() {
        // No ids at all (a task that failed validation): no primitive can name an object.
        super::node(&mut schema, "/$defs/ObjectId")["enum"] = json!([]);
    }
    let base = super::definition(&schema, "DecomposedStepDoc");
    let items: Vec<Value> = (0..steps)
        .map(|i| {
            let mut item = base.clone();
            item["properties"]["step"] = json!({"type": "integer", "const": i + 1});
            let primitives = &mut item["properties"]["primitives"];
            primitives["minItems"] = json!(1);
            primitives["maxItems"] = json!(MAX_PRIMITIVES);
            item
        })
        .collect();
    let array = super::node(&mut schema, "/properties/steps");
    array["prefixItems"] = Value::Array(items);
    array["items"] = Value::Bool(false);
    array["minItems"] = json!(steps);
    array["maxItems"] = json!(steps);
    schema
}

/// An upper bound on the tokens of a decomposition of `steps` steps.
pub fn max_tokens(steps: usize) -> usize {
    // A primitive is ~10-16 tokens, most of them forced.
    16 + steps * (8 + 16 * MAX_PRIMITIVES)
}

/// The plan of S_t: its performed steps in order, each with its description, the products
/// it makes and the decoded primitives.
pub fn plan(
    doc: DecompositionDoc,
    s_t: &TargetSequence,
    products: &[ProductCandidate],
) -> Result<Plan, String> {
    let performed: Vec<_> = s_t.performed().collect();
    if doc.steps.len() != performed.len() {
        return Err(format!(
            "{} decomposed steps for {} steps of S_t",
            doc.steps.len(),
            performed.len()
        ));
    }
    let steps = doc
        .steps
        .into_iter()
        .zip(performed)
        .enumerate()
        .map(|(i, (decomposed, step))| StepPlan {
            step: i,
            description: step.text.clone(),
            makes: step
                .makes
                .iter()
                .map(|id| Product {
                    id: ObjectId::from(id.as_str()),
                    name: products
                        .iter()
                        .find(|p| &p.id == id)
                        .map_or_else(|| id.clone(), |p| p.name.clone()),
                    vessel: None,
                })
                .collect(),
            primitives: decomposed.primitives,
        })
        .collect();
    Ok(Plan { steps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::json::check_supported;
    use crate::transfer::stages::target_sequence::{Decision, TargetStep};

    #[test]
    fn ids_are_narrowed_and_each_step_is_numbered() {
        let schema = schema(2, &["pot".into(), "stove".into()]);
        check_supported(&schema).unwrap();
        assert_eq!(schema["$defs"]["ObjectId"]["enum"], json!(["pot", "stove"]));
        let items = schema["properties"]["steps"]["prefixItems"]
            .as_array()
            .unwrap();
        assert_eq!(items.len(), 2);
        assert_eq!(items[1]["properties"]["step"]["const"], 2);
        assert_eq!(
            items[1]["properties"]["primitives"]["maxItems"],
            MAX_PRIMITIVES
        );
    }

    #[test]
    fn the_plan_follows_the_performed_steps_with_their_products() {
        let step = |decision, text: &str, makes: &[&str]| TargetStep {
            source: Some(0),
            decision,
            text: text.into(),
            objects: vec!["bowl".into()],
            makes: makes.iter().map(|s| s.to_string()).collect(),
        };
        let s_t = TargetSequence {
            steps: vec![
                step(Decision::Drop, "", &[]),
                step(Decision::Modify, "Mix the dough", &["made:dough"]),
            ],
        };
        let products = vec![ProductCandidate {
            id: "made:dough".into(),
            name: "dough".into(),
        }];
        let doc: DecompositionDoc = serde_json::from_value(json!({"steps": [
            {"step": 1, "primitives": [{"primitive": "move", "object": "bowl"}]}
        ]}))
        .unwrap();
        let plan = plan(doc, &s_t, &products).unwrap();
        assert_eq!(plan.steps.len(), 1);
        assert_eq!(plan.steps[0].description, "Mix the dough");
        assert_eq!(plan.steps[0].makes[0].name, "dough");
        assert_eq!(plan.steps[0].primitives, [Primitive::move_to("bowl")]);
    }
}
