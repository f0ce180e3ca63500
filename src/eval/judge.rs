//! The rule judge, in place of the paper's human raters, who accepted a transfer that (1) uses
//! available objects and (2) follows an appropriate procedure for the core activity:
//!
//! - **grounded** — every object S_t uses exists in G_t or is made by an earlier step: each
//!   performed step's object ids are G_t ids or products made by it or an earlier step, and
//!   every object its *text* names (a lexicon or source-scene name or a surface form of the
//!   object vocabulary, as whole words, plurals allowed, longest first) is a G_t object, or the
//!   head of one (`pan` for `frying pan`), or a product made so far; a surface form counts
//!   when the canonical name it stands for does ("green pepper" is the bell pepper, "gas
//!   cooker" the stove: hand labels failed copies that kept "Cut green pepper." in a kitchen
//!   with no pepper, which a lexicon-only reading let through). Φts's schema makes the ids
//!   right by construction; the text is where a model still writes "fry the steak in the
//!   pan" into a kitchen without pan or steak.
//! - **roles** — every required role of the task ([`crate::data::requirements`]) that S itself
//!   performs is filled, in S_t, by an object its acceptable functional classes admit. S
//!   performs a role when S, copied into its own scene G, uses an object of G the role admits
//!   (read as below): the requirements list a video's objects, and copying S verbatim into a
//!   kitchen holding all its portable objects failed roles in 59 of the 76 feasible pairs at
//!   inclusion 1.0 (a chopping video's bowl that no step touches; the oil of "Fry dough"),
//!   where hand labels accepted such copies. An object is used by S_t when a performed step
//!   lists its id, its text names it or a shorter form of its name (`pan` for
//!   `frying pan`, `oil` for `olive oil`), or the step's verb needs what the object affords: a
//!   cook verb uses G_t's heat sources, wash and fill its water, cut its cutting tools (the
//!   executor's needs, [`crate::eval::activity`]), season its seasonings (the lexicon's
//!   class). A reader takes "toast the bread in the pan" to use the stove; hand labels showed
//!   a judge that asked for the stove by name rejecting transfers every reader accepted.
//!   Two more conditions, both from hand labels of SmolLM2's transfers that a judge without
//!   them passed: a step fills a role only where it does what S did with the role's object
//!   (it is kept or modified from a step of S that used one, or S_t adds it: "break green
//!   pea" bound to the steak, with "Prepare steak" dropped, fills no steak role); and an
//!   ingredient S uses for a role and G_t has must be used by S_t (a chopping video's spinach
//!   dropped from a kitchen that has spinach fails, though the pepper fills the role).
//! - **executable** — the decomposed plan passes the executor: every step executable, at least
//!   one step performed. The executor's failure kinds are kept for the breakdown, and
//!   ProgPrompt's Exec (share of executable steps) beside it.
//!
//! Success is grounded ∧ roles ∧ executable; a procedure verdict
//! ([`crate::eval::procedure`]) joins it only when a judge model is given. The rule baseline
//! makes no plan and is judged on grounded ∧ roles.
//!
//! The judge reads substitution knowledge and task requirements; it renders no prompt.

use crate::data::scene::ObjectCategory;
use crate::data::{Dataset, EvalPair, TaskRequirements};
use crate::eval::activity::{action_of, affordances, need};
use crate::eval::record::{Criterion, ExecVerdict, RoleFill, RolesVerdict, Verdict};
use crate::eval::text::{heads, words, NameIndex};
use crate::transfer::executor::Execution;
use crate::transfer::plan::ActionGroup;
use crate::transfer::scene::Scene;
use crate::transfer::stages::{TargetSequence, TargetStep};
use std::collections::{BTreeMap, BTreeSet};

/// The judge of one dataset: its lexicon, substitution knowledge and requirements.
pub struct Judge<'a> {
    dataset: &'a Dataset,
    /// Every object name a step text may mention: the lexicon's names and the object
    /// vocabulary's surface forms.
    vocabulary: Vec<&'a str>,
    /// Surface forms of the object vocabulary (`green pepper`, `gas cooker`, `frypan`) and the
    /// canonical names they stand for (`bell pepper`, `stove`, `frying pan`), the ones the
    /// scene graphs use. Generic concepts (`vegetables`) are left out: they name no object;
    /// so are one-word forms that are verbs.
    aliases: BTreeMap<&'a str, Vec<&'a str>>,
}

impl<'a> Judge<'a> {
    pub fn new(dataset: &'a Dataset) -> Judge<'a> {
        let mut vocabulary: Vec<&str> = dataset
            .lexicon
            .entries
            .iter()
            .map(|e| e.name.as_str())
            .collect();
        let mut aliases: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        // A one-word surface form that is also a verb ("fries", "fry" for french fries) would
        // read "Fry the potatoes" as naming fries.
        let verb_like = |a: &str| words(a).len() == 1 && action_of(a).is_some();
        for concept in dataset.vocabulary.objects.iter().filter(|c| !c.generic) {
            for alias in concept
                .aliases
                .iter()
                .filter(|a| **a != concept.name && !verb_like(a))
            {
                aliases
                    .entry(alias.as_str())
                    .or_default()
                    .push(&concept.name);
            }
        }
        vocabulary.extend(aliases.keys().copied());
        vocabulary.sort_unstable();
        vocabulary.dedup();
        Judge {
            dataset,
            vocabulary,
            aliases,
        }
    }

    /// The names a mention may stand for: itself, and the canonical names it is a surface form
    /// of. "Cut green pepper" names the bell pepper; a kitchen without one lacks it.
    fn readings<'b>(&'b self, mention: &'b str) -> impl Iterator<Item = &'b str> + 'b {
        std::iter::once(mention).chain(
            self.aliases
                .get(mention)
                .into_iter()
                .flat_map(|names| names.iter().copied()),
        )
    }

    pub fn dataset(&self) -> &'a Dataset {
        self.dataset
    }

    /// The requirements of a pair's source video, if annotated.
    pub fn requirements(&self, pair: &EvalPair) -> Option<&'a TaskRequirements> {
        self.dataset.requirements.get(&pair.source_video)
    }

    /// Grounded: see the module docs. `source` is the source scene (its names count as
    /// objects a text may mention, besides the lexicon's).
    pub fn grounded(
        &self,
        source: &Scene,
        target: &Scene,
        sequence: &TargetSequence,
        product_names: &BTreeMap<String, String>,
    ) -> Criterion {
        let mut vocabulary = self.vocabulary.clone();
        vocabulary.extend(source.nodes.iter().map(|n| n.name.as_str()));
        vocabulary.extend(target.nodes.iter().map(|n| n.name.as_str()));
        vocabulary.sort_unstable();
        vocabulary.dedup();
        let index = NameIndex::new(vocabulary);
        let mut made: BTreeSet<&str> = BTreeSet::new();
        let mut problems = Vec::new();
        for (k, step) in sequence.performed().enumerate() {
            made.extend(step.makes.iter().map(String::as_str));
            for id in &step.objects {
                if target.node(id).is_none() && !made.contains(id.as_str()) {
                    problems.push(format!(
                        "step {} uses `{id}`, which is neither an object of G_t nor made by \
                         this or an earlier step",
                        k + 1
                    ));
                }
            }
            let listed: Vec<&str> = step
                .objects
                .iter()
                .filter_map(|id| target.node(id).map(|n| n.name.as_str()))
                .collect();
            for name in index.mentions(&step.text) {
                let present = |name: &str| {
                    target.nodes.iter().any(|n| heads(name, &n.name))
                        || made
                            .iter()
                            .filter_map(|id| product_names.get(*id))
                            .any(|p| heads(name, p) || heads(p, name))
                        || listed.iter().any(|n| heads(name, n))
                };
                if !self.readings(name).any(present) {
                    problems.push(format!(
                        "step {} (\"{}\") names `{name}`, which G_t does not have",
                        k + 1,
                        step.text
                    ));
                }
            }
        }
        Criterion::from_problems(problems)
    }

    /// The names of the G_t objects S_t uses (see the module docs): listed by id in a
    /// performed step, named in its text in full or by a shorter form, or needed by its verb.
    pub fn used_objects(&self, target: &Scene, sequence: &TargetSequence) -> BTreeSet<String> {
        self.uses_by_step(target, sequence)
            .into_iter()
            .flat_map(|step| step.objects)
            .collect()
    }

    /// [`Judge::used_objects`] step by step: for each performed step, the source step it comes
    /// from and the names of the objects it uses.
    pub fn uses_by_step(&self, target: &Scene, sequence: &TargetSequence) -> Vec<StepUse> {
        // G_t's names and their last words: "pan" is then a mention that `heads` maps to
        // "frying pan", whether or not the lexicon lists "pan" itself.
        let mut vocabulary = self.vocabulary.clone();
        for node in &target.nodes {
            vocabulary.push(node.name.as_str());
            if let Some((_, last)) = node.name.trim().rsplit_once(' ') {
                vocabulary.push(last);
            }
        }
        vocabulary.sort_unstable();
        vocabulary.dedup();
        let index = NameIndex::new(vocabulary);
        sequence
            .performed()
            .map(|step| StepUse {
                source: step.source,
                objects: self.step_uses(&index, target, step),
            })
            .collect()
    }

    fn step_uses(&self, index: &NameIndex, target: &Scene, step: &TargetStep) -> BTreeSet<String> {
        let mut used = BTreeSet::new();
        for id in &step.objects {
            if let Some(node) = target.node(id) {
                used.insert(node.name.clone());
            }
        }
        for name in index.mentions(&step.text) {
            for reading in self.readings(name) {
                for node in target.nodes.iter().filter(|n| heads(reading, &n.name)) {
                    used.insert(node.name.clone());
                }
            }
        }
        for word in words(&step.text) {
            let Some(group) = action_of(&word).map(|a| a.group()) else {
                continue;
            };
            if group == ActionGroup::Season {
                // "Season the vegetables" uses a seasoning, which no affordance names:
                // the lexicon's seasoning class does.
                for node in target.nodes.iter().filter(|n| self.is_seasoning(&n.name)) {
                    used.insert(node.name.clone());
                }
            }
            let Some((_, affords)) = need(group) else {
                continue;
            };
            for node in target.nodes.iter().filter(|n| affords(&affordances(n))) {
                used.insert(node.name.clone());
            }
        }
        used
    }

    fn is_seasoning(&self, name: &str) -> bool {
        self.dataset
            .lexicon
            .class_path(name)
            .is_some_and(|path| path.starts_with("ingredient/seasoning/"))
    }

    /// The roles S itself performs in G: those with an admitted object of G that S uses, read
    /// as S_t is read ([`Judge::used_objects`] of S copied into its own scene, with the object
    /// ids the rule baseline finds by name). The requirements name a video's objects (its bowl,
    /// its oil); a role whose object S never touches is not part of the procedure S_t must
    /// follow.
    pub fn roles_performed_by_source(
        &self,
        requirements: &TaskRequirements,
        source_sequence: &[String],
        source: &Scene,
    ) -> BTreeSet<String> {
        self.source_roles(requirements, source_sequence, source)
            .into_keys()
            .collect()
    }

    /// How S performs each role it performs ([`Judge::roles_performed_by_source`]): in which
    /// of its steps, with which of its ingredients.
    pub fn source_roles(
        &self,
        requirements: &TaskRequirements,
        source_sequence: &[String],
        source: &Scene,
    ) -> BTreeMap<String, SourceRole> {
        let identity =
            crate::eval::baseline::transfer(source_sequence, source, source, &self.dataset.lexicon);
        let uses = self.uses_by_step(source, &identity);
        let mut roles = BTreeMap::new();
        for role in &requirements.roles {
            let mut performed = SourceRole::default();
            for step in &uses {
                for node in source.nodes.iter().filter(|n| {
                    step.objects.contains(&n.name)
                        && role.admits(&n.name, &self.dataset.lexicon, &self.dataset.substitutions)
                }) {
                    performed.steps.extend(step.source);
                    if node.category == Some(ObjectCategory::Ingredient) {
                        performed.ingredients.insert(node.name.clone());
                    }
                }
            }
            if !performed.steps.is_empty() {
                roles.insert(role.role.clone(), performed);
            }
        }
        roles
    }

    /// Roles: see the module docs. `performed` says how S performs its roles
    /// ([`Judge::source_roles`]): only those are required.
    pub fn roles(
        &self,
        requirements: &TaskRequirements,
        pair: &EvalPair,
        uses: &[StepUse],
        performed: &BTreeMap<String, SourceRole>,
    ) -> RolesVerdict {
        let used_anywhere: BTreeSet<&str> = uses
            .iter()
            .flat_map(|s| s.objects.iter().map(String::as_str))
            .collect();
        let roles: Vec<RoleFill> = requirements
            .roles
            .iter()
            .map(|role| {
                let candidates: Vec<String> = role
                    .candidates(
                        &pair.target_scene,
                        &self.dataset.lexicon,
                        &self.dataset.substitutions,
                    )
                    .into_iter()
                    .map(str::to_owned)
                    .collect();
                let in_source = performed.get(&role.role);
                // A step fills the role where it does what S did with the role's object: it
                // comes from a step of S that used one, or S_t added it. "Break green pea"
                // bound to the steak fills no steak role.
                let fills = |step: &StepUse| {
                    step.source
                        .is_none_or(|k| in_source.is_none_or(|r| r.steps.contains(&k)))
                };
                let filled_by = candidates
                    .iter()
                    .find(|c| uses.iter().any(|s| fills(s) && s.objects.contains(*c)))
                    .cloned();
                let left_out = in_source
                    .map(|r| {
                        r.ingredients
                            .iter()
                            .filter(|name| {
                                pair.target_scene.nodes.iter().any(|n| &n.name == *name)
                                    && !used_anywhere.contains(name.as_str())
                            })
                            .cloned()
                            .collect()
                    })
                    .unwrap_or_default();
                RoleFill {
                    role: role.role.clone(),
                    filled_by,
                    candidates,
                    required: in_source.is_some(),
                    left_out,
                }
            })
            .collect();
        RolesVerdict {
            pass: roles
                .iter()
                .all(|r| !r.required || (r.filled_by.is_some() && r.left_out.is_empty())),
            roles,
        }
    }

    /// Executable: see the module docs.
    pub fn executable(execution: &Execution) -> ExecVerdict {
        let mut failure_kinds: BTreeMap<String, usize> = BTreeMap::new();
        for finding in execution.failures() {
            *failure_kinds.entry(kind_name(&finding.kind)).or_default() += 1;
        }
        ExecVerdict {
            pass: execution.executable && !execution.steps.is_empty(),
            exec_share: execution.executable_share(),
            failure_kinds,
            first_failure: execution.first_failure().map(|f| f.to_string()),
        }
    }

    /// Every rule criterion of one S_t. `execution` is `None` for the baseline.
    #[allow(clippy::too_many_arguments)]
    pub fn judge(
        &self,
        pair: &EvalPair,
        requirements: &TaskRequirements,
        source_sequence: &[String],
        source: &Scene,
        target: &Scene,
        sequence: &TargetSequence,
        product_names: &BTreeMap<String, String>,
        execution: Option<&Execution>,
    ) -> Verdict {
        let grounded = self.grounded(source, target, sequence, product_names);
        let uses = self.uses_by_step(target, sequence);
        let performed = self.source_roles(requirements, source_sequence, source);
        let roles = self.roles(requirements, pair, &uses, &performed);
        let executable = execution.map(Judge::executable);
        let success = grounded.pass && roles.pass && executable.as_ref().is_none_or(|e| e.pass);
        Verdict {
            grounded,
            roles,
            executable,
            procedure: None,
            success,
        }
    }
}

/// The objects one performed step of a sequence uses ([`Judge::uses_by_step`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepUse {
    /// Index into S of the source step it comes from; `None` for an added step.
    pub source: Option<usize>,
    /// Names of the scene's objects it uses.
    pub objects: BTreeSet<String>,
}

/// How S performs one role in its own scene ([`Judge::source_roles`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SourceRole {
    /// Indices into S of the steps that use an object the role admits.
    pub steps: BTreeSet<usize>,
    /// The ingredients among those objects (by name).
    pub ingredients: BTreeSet<String>,
}

/// The snake_case name of a finding kind, as in the executor's JSON.
fn kind_name(kind: &crate::transfer::executor::FindingKind) -> String {
    serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| kind.as_str().replace(' ', "_"))
}

/// The verdict of a transfer that produced no S_t: every criterion failed with `why`.
pub fn failed_verdict(why: &str, with_plan: bool) -> Verdict {
    Verdict {
        grounded: Criterion::from_problems(vec![why.to_owned()]),
        roles: RolesVerdict {
            pass: false,
            roles: Vec::new(),
        },
        executable: with_plan.then(|| ExecVerdict {
            pass: false,
            exec_share: None,
            failure_kinds: BTreeMap::new(),
            first_failure: Some(why.to_owned()),
        }),
        procedure: None,
        success: false,
    }
}
