//! [`PairContext`]: everything about one task that its calls share — the rendered S, G and
//! G_t blocks, p_rag, the enums the stage schemas are narrowed to — and the request of each
//! stage built from them, in the block order [`crate::transfer::prompt`] describes.

use super::error::TransferError;
use super::prompt::{self, messages};
use super::rag::RetrievedContext;
use super::render::{numbered, object_names, one_line, scene_listing};
use super::stages::decompose;
use super::stages::target_sequence::{self, ProductCandidate};
use super::stages::{
    common_property, core_activity, core_property, target_property, CoreActivity, CoreProperty,
    Stage, TargetSequence,
};
use super::task::TransferTask;
use crate::engine::json::JsonLayout;
use crate::engine::{GenerateOptions, GenerateRequest, Message, Prompt, SamplingOptions};
use minijinja::context;
use serde_json::Value;

/// One model call of a stage: its prompt, its narrowed schema and its token budget.
#[derive(Debug, Clone, PartialEq)]
pub struct StageCall {
    pub stage: Stage,
    pub messages: Vec<Message>,
    pub schema: Value,
    pub max_tokens: usize,
}

impl StageCall {
    /// The engine request: the schema in the compact layout (the fewest tokens), decoded
    /// with `sampling`.
    pub fn request(&self, sampling: &SamplingOptions) -> GenerateRequest {
        let mut schema = self.schema.clone();
        JsonLayout::Compact.apply_to(&mut schema);
        GenerateRequest {
            prompt: Prompt::Chat(self.messages.clone()),
            options: GenerateOptions {
                max_tokens: self.max_tokens,
                sampling: sampling.clone(),
                json_schema: Some(schema),
                ..GenerateOptions::default()
            },
        }
    }
}

/// What Φts is told besides S, G and G_t (which of these a variant has).
#[derive(Debug, Clone, Copy, Default)]
pub struct Guidance<'a> {
    pub core_activity: Option<&'a CoreActivity>,
    pub core_property: Option<&'a CoreProperty>,
    pub target_property: Option<&'a CoreProperty>,
}

/// A rewrite request: the previous S_t and what the executor found wrong with it.
#[derive(Debug, Clone, Copy)]
pub struct Refinement<'a> {
    pub previous: &'a TargetSequence,
    pub findings: &'a [String],
}

/// The shared renderings and enums of one task.
pub struct PairContext {
    pub task: TransferTask,
    system: String,
    source_block: String,
    target_block: String,
    retrieval_block: Option<String>,
    pub retrieval: Option<RetrievedContext>,
    /// Candidates for C's noun (words of G's names).
    pub nouns: Vec<String>,
    /// G's object names (object values of P).
    pub source_names: Vec<String>,
    /// G_t's object names (object values of P_t).
    pub target_names: Vec<String>,
    /// What Φts and decomposition may name: G_t's ids, then the products'.
    pub target_ids: Vec<String>,
    pub products: Vec<ProductCandidate>,
}

/// `- cook: cooking method = roasting; cooking vessel = frying pan` per dictionary.
fn property_lines(c: &CoreActivity, p: &CoreProperty) -> String {
    p.dictionaries()
        .iter()
        .map(|(dictionary, entries)| {
            let word = if *dictionary == "verb" {
                &c.verb
            } else {
                &c.noun
            };
            let pairs: Vec<String> = entries
                .iter()
                .map(|e| format!("{} = {}", e.key, e.value))
                .collect();
            format!("- {word}: {}", pairs.join("; "))
        })
        .collect::<Vec<_>>()
        .join("\n")
}

impl PairContext {
    /// Renders the shared blocks of `task` (assumed valid) and, when given, its p_rag.
    pub fn new(
        task: TransferTask,
        retrieval: Option<RetrievedContext>,
    ) -> Result<PairContext, TransferError> {
        let products = target_sequence::product_candidates(&task.source_scene, &task.target_scene);
        let system = prompt::system()?;
        let source_block = prompt::render(
            "source.jinja",
            context! {
                steps => numbered(&task.source_sequence),
                scene => if task.source_scene.nodes.is_empty() {
                    "(no objects given)".to_owned()
                } else {
                    scene_listing(&task.source_scene)
                },
            },
        )?;
        let product_list: Vec<String> = products
            .iter()
            .map(|p| format!("{} ({})", p.id, p.name))
            .collect();
        let target_block = prompt::render(
            "target.jinja",
            context! {
                scene => scene_listing(&task.target_scene),
                products => product_list.join(", "),
            },
        )?;
        let retrieval_block = match &retrieval {
            Some(r) => Some(prompt::render(
                "retrieval.jinja",
                context! { goal_steps => &r.goal_step, spatial => &r.spatial },
            )?),
            None => None,
        };
        let mut target_ids: Vec<String> = task.target_scene.ids().map(str::to_owned).collect();
        target_ids.extend(products.iter().map(|p| p.id.clone()));
        Ok(PairContext {
            nouns: core_activity::noun_candidates(&task.source_scene, &task.source_sequence),
            source_names: object_names(&task.source_scene),
            target_names: object_names(&task.target_scene),
            target_ids,
            products,
            system,
            source_block,
            target_block,
            retrieval_block,
            retrieval,
            task,
        })
    }

    /// A name for the task in messages: its id, else "the task".
    pub fn task_name(&self) -> String {
        self.task.id.clone().unwrap_or_else(|| "the task".into())
    }

    fn retrieval_block(&self, rag: bool) -> Result<&str, TransferError> {
        if !rag {
            return Ok("");
        }
        self.retrieval_block
            .as_deref()
            .ok_or(TransferError::RetrievalMissing)
    }

    fn known(
        &self,
        c: Option<&CoreActivity>,
        p: Option<&CoreProperty>,
        p_cp: Option<&CoreProperty>,
        p_t: Option<&CoreProperty>,
    ) -> Result<String, TransferError> {
        let lines = |x: Option<&CoreProperty>| match (c, x) {
            (Some(c), Some(x)) => property_lines(c, x),
            _ => String::new(),
        };
        Ok(prompt::render(
            "representations.jinja",
            context! {
                c => c.map(|c| c.to_string()).unwrap_or_default(),
                p => lines(p),
                p_cp => lines(p_cp),
                p_t => lines(p_t),
            },
        )?)
    }

    /// Φc: C from S and G (and p_rag).
    pub fn core_activity(&self, rag: bool) -> Result<StageCall, TransferError> {
        let schema = core_activity::schema(&self.nouns).ok_or_else(|| TransferError::NoNoun {
            task: self.task_name(),
        })?;
        let tail = prompt::render("core_activity.jinja", context! {})?;
        Ok(StageCall {
            stage: Stage::CoreActivity,
            messages: messages(
                &self.system,
                &[&self.source_block, self.retrieval_block(rag)?, &tail],
            ),
            schema,
            max_tokens: 48,
        })
    }

    /// Φp: P from S, C and G (and p_rag).
    pub fn core_property(&self, rag: bool, c: &CoreActivity) -> Result<StageCall, TransferError> {
        let tail = prompt::render(
            "core_property.jinja",
            context! { verb => &c.verb, noun => &c.noun },
        )?;
        Ok(StageCall {
            stage: Stage::CoreProperty,
            messages: messages(
                &self.system,
                &[&self.source_block, self.retrieval_block(rag)?, &tail],
            ),
            schema: core_property::schema(&self.source_names),
            max_tokens: 220,
        })
    }

    /// Φcp: P_cp from S, C, P, G and G_t.
    pub fn common_property(
        &self,
        c: &CoreActivity,
        p: &CoreProperty,
    ) -> Result<StageCall, TransferError> {
        let known = self.known(Some(c), Some(p), None, None)?;
        let tail = prompt::render("common_property.jinja", context! {})?;
        Ok(StageCall {
            stage: Stage::CommonProperty,
            messages: messages(
                &self.system,
                &[&self.source_block, &self.target_block, &known, &tail],
            ),
            schema: common_property::schema(p),
            max_tokens: 160,
        })
    }

    /// Φtp: P_t from S, C, P, P_cp, G and G_t.
    pub fn target_property(
        &self,
        c: &CoreActivity,
        p: &CoreProperty,
        p_cp: &CoreProperty,
    ) -> Result<StageCall, TransferError> {
        let known = self.known(Some(c), Some(p), Some(p_cp), None)?;
        let tail = prompt::render("target_property.jinja", context! {})?;
        Ok(StageCall {
            stage: Stage::TargetProperty,
            messages: messages(
                &self.system,
                &[&self.source_block, &self.target_block, &known, &tail],
            ),
            schema: target_property::schema(p_cp, &self.target_names),
            max_tokens: 200,
        })
    }

    /// Φts: S_t from S, G, G_t and what the variant knows; with `refinement`, a rewrite.
    pub fn target_sequence(
        &self,
        guidance: Guidance<'_>,
        refinement: Option<Refinement<'_>>,
    ) -> Result<StageCall, TransferError> {
        let known = self.known(
            guidance.core_activity,
            guidance.core_property,
            None,
            guidance.target_property,
        )?;
        let tail = prompt::render(
            "target_sequence.jinja",
            context! {
                guided => guidance.core_activity.is_some(),
                with_property => guidance.target_property.is_some(),
                products => !self.products.is_empty(),
            },
        )?;
        let refine = match refinement {
            Some(r) => prompt::render(
                "refine.jinja",
                context! {
                    previous => r.previous.listing(),
                    findings => r.findings.iter().map(|f| one_line(f)).collect::<Vec<_>>(),
                },
            )?,
            None => String::new(),
        };
        let steps = &self.task.source_sequence;
        Ok(StageCall {
            stage: Stage::TargetSequence,
            messages: messages(
                &self.system,
                &[
                    &self.source_block,
                    &self.target_block,
                    &known,
                    &tail,
                    &refine,
                ],
            ),
            schema: target_sequence::schema(steps, &self.target_ids),
            max_tokens: target_sequence::max_tokens(steps.len()),
        })
    }

    /// Decomposition: the performed steps of `s_t` into primitives over G_t's ids.
    pub fn decompose(&self, s_t: &TargetSequence) -> Result<StageCall, TransferError> {
        let tail = prompt::render(
            "decompose.jinja",
            context! { steps => s_t.listing(), products => !self.products.is_empty() },
        )?;
        let steps = s_t.performed().count();
        Ok(StageCall {
            stage: Stage::Decompose,
            messages: messages(
                &self.system,
                &[&self.source_block, &self.target_block, &tail],
            ),
            schema: decompose::schema(steps, &self.target_ids),
            max_tokens: decompose::max_tokens(steps),
        })
    }
}
