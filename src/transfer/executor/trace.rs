//! What an execution returns: a verdict per step, findings a person (or the refinement stage's
//! model) can act on, and a per-primitive trace a report replays without re-running anything.

use crate::transfer::executor::affordance::Affordances;
use crate::transfer::executor::state::{AgentState, Change, WorldState};
use crate::transfer::plan::{ObjectId, Primitive};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// Why a primitive (or a step's product) failed, or why it was unnecessary.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FindingKind {
    // An id that is neither an object of the target scene nor a product of the plan.
    UnknownObject,
    // A precondition that never held so far: a missing step (open the drawer, move to the
    // stove, take the knife), or a product used before the step that makes it.
    UnmetPrecondition,
    // The object cannot do this at all: carry the counter, open a plate, cut with no knife in
    // the scene, put something into itself.
    Affordance,
    // A precondition that held earlier in the plan and was undone before it was needed:
    // the steps are in the wrong order.
    WrongOrder,
    // A product the executor cannot make: its id is empty, is a scene id or was made before.
    InvalidProduct,
    // A warning, not a failure: the primitive's effect already held (open what is open, take
    // what is held, move where the agent is).
    AdditionalStep,
}

impl FindingKind {
    /// False only for [`FindingKind::AdditionalStep`].
    pub fn is_failure(self) -> bool {
        self != FindingKind::AdditionalStep
    }

    pub fn as_str(self) -> &'static str {
        match self {
            FindingKind::UnknownObject => "unknown object",
            FindingKind::UnmetPrecondition => "unmet precondition",
            FindingKind::Affordance => "affordance",
            FindingKind::WrongOrder => "wrong order",
            FindingKind::InvalidProduct => "invalid product",
            FindingKind::AdditionalStep => "additional step",
        }
    }
}

/// A place in the plan: a step (its index in S_t) and a primitive of it, or the step's start
/// (where its products are made).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
pub struct Position {
    /// Index of the step in S_t (0-based).
    pub step: usize,
    /// Index of the primitive in the step (0-based); `None` for the step's start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub primitive: Option<usize>,
}

/// Steps and primitives are numbered from 1 for people and prompts.
impl fmt::Display for Position {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.primitive {
            Some(p) => write!(f, "step {}, primitive {}", self.step + 1, p + 1),
            None => write!(f, "the start of step {}", self.step + 1),
        }
    }
}

/// One failure or warning.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Finding {
    pub kind: FindingKind,
    pub at: Position,
    /// The primitive, in the paper's notation (`take(knife_1)`); absent for a step's products.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub primitive: Option<String>,
    /// What is wrong and what would fix it.
    pub message: String,
    /// For [`FindingKind::WrongOrder`]: the primitive after which the precondition stopped
    /// holding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub undone_at: Option<Position>,
}

/// `step 3, primitive 2 take(knife_1): knife_1 is inside drawer_1, which is closed; open
/// drawer_1 first`: what the refinement stage shows a model.
impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.primitive {
            Some(primitive) => write!(f, "{} {primitive}: {}", self.at, self.message),
            None => write!(f, "step {}: {}", self.at.step + 1, self.message),
        }
    }
}

/// How one primitive went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    // Executed; its changes are applied.
    Done,
    // Executed, but its effect already held (an additional-step warning); nothing changed.
    Redundant,
    // Not executable; nothing changed and execution went on with the next primitive.
    Failed,
}

/// One primitive in the trace, with the agent after it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PrimitiveRun {
    pub primitive: Primitive,
    pub outcome: Outcome,
    /// The failure or warning, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finding: Option<Finding>,
    /// What changed (empty unless `outcome` is `done`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub changes: Vec<Change>,
    /// Where the agent is and what it holds after this primitive.
    pub agent: AgentState,
}

/// One step in the trace.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct StepRun {
    /// Index in S_t.
    pub step: usize,
    pub description: String,
    /// The products made at the step's start.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub made: Vec<Change>,
    /// Problems with the step's products.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub findings: Vec<Finding>,
    pub primitives: Vec<PrimitiveRun>,
    /// No product problem and no failed primitive.
    pub executable: bool,
}

impl StepRun {
    /// The step's failures and warnings, products first, then primitives in order.
    pub fn findings(&self) -> impl Iterator<Item = &Finding> {
        self.findings
            .iter()
            .chain(self.primitives.iter().filter_map(|p| p.finding.as_ref()))
    }
}

/// The executor's verdict on a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Execution {
    /// What each object affords (by id), as the executor decided it.
    pub affordances: BTreeMap<ObjectId, Affordances>,
    /// The world before the first step; [`Execution::replay`] rebuilds every later state.
    pub initial: WorldState,
    pub steps: Vec<StepRun>,
    /// Every step executable.
    pub executable: bool,
    /// How many steps are executable.
    pub executable_steps: usize,
}

impl Execution {
    /// Every finding that is a failure, in plan order.
    pub fn failures(&self) -> impl Iterator<Item = &Finding> {
        self.findings().filter(|f| f.kind.is_failure())
    }

    /// Every additional-step warning, in plan order.
    pub fn warnings(&self) -> impl Iterator<Item = &Finding> {
        self.findings().filter(|f| !f.kind.is_failure())
    }

    /// Every finding, in plan order.
    pub fn findings(&self) -> impl Iterator<Item = &Finding> {
        self.steps.iter().flat_map(StepRun::findings)
    }

    /// The first failure: what the report highlights and refinement fixes first.
    pub fn first_failure(&self) -> Option<&Finding> {
        self.failures().next()
    }

    /// ProgPrompt's Exec: the share of steps that are executable; `None` for a plan with no
    /// steps.
    pub fn executable_share(&self) -> Option<f64> {
        (!self.steps.is_empty()).then(|| self.executable_steps as f64 / self.steps.len() as f64)
    }

    /// The world after each step's start and each primitive, in order, rebuilt from
    /// [`Execution::initial`] and the recorded changes.
    pub fn replay(&self) -> Vec<(Position, WorldState)> {
        let mut world = self.initial.clone();
        let mut states = Vec::new();
        for step in &self.steps {
            for change in &step.made {
                world.apply(change);
            }
            states.push((
                Position {
                    step: step.step,
                    primitive: None,
                },
                world.clone(),
            ));
            for (i, run) in step.primitives.iter().enumerate() {
                for change in &run.changes {
                    world.apply(change);
                }
                states.push((
                    Position {
                        step: step.step,
                        primitive: Some(i),
                    },
                    world.clone(),
                ));
            }
        }
        states
    }
}

/// A short readable verdict: the count of executable steps, then every finding.
impl fmt::Display for Execution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "executable: {} of {} steps",
            self.executable_steps,
            self.steps.len()
        )?;
        for finding in self.findings() {
            let label = if finding.kind.is_failure() {
                finding.kind.as_str()
            } else {
                "warning"
            };
            write!(f, "\n  [{label}] {finding}")?;
        }
        Ok(())
    }
}
