//! The predicted core activity C = [verb, noun], judged two ways:
//!
//! **Feasibility in G_t** (the paper's per-variant filter (b), where its authors excluded by
//! hand the pairs "where execution of the predicted core activity is impossible"). A predicted
//! activity is feasible when both halves are:
//!
//! - the **noun**: a G_t object's name contains it (as whole words, plurals allowed); or else
//!   every required role whose source objects the noun names (the source-scene objects whose
//!   names contain it) has an acceptable object in G_t; or else, for a noun that names no
//!   role's object, G_t holds an object of the same lexicon class (the class path without its
//!   last segment: `ingredient/protein/meat` for `beef`); a noun that names no source object
//!   of the lexicon (a product such as `sandwich`, or a word of S) is as feasible as the task
//!   (filter (a), every role fillable).
//! - the **verb**: when it is (a form of) an executor action, G_t has what that action needs
//!   somewhere — something that heats for `cook`/`fry`/`bake`/..., a cutting tool for
//!   `cut`/`slice`/`chop`, a peeler or cutting tool for `peel`, a grater, a masher, a rolling
//!   pin, a water source for `wash`/`fill`, a blender, a wiping cloth (affordances as the
//!   executor decides them). Other verbs (`make`, `prepare`, `serve`) need nothing.
//!
//! **Accuracy against the reference** (H2: retrieval improves goal prediction). The reference
//! is the record's requirements' `activity` ("fry potatoes and squid rings"). The verb matches
//! when its base form is the base form of a word of the reference, or both are executor actions
//! of one group (`fry` ~ `cook` ~ `bake`); the noun matches when a word of it, singular, is a
//! word of the reference other than its verbs, or when it and such a word are lexicon names of
//! one lexicon class (`beef` ~ `steak`).

use crate::data::{Dataset, EvalPair, Lexicon, TaskRequirements};
use crate::eval::record::ActivityVerdict;
use crate::eval::text::{heads, noun_lemma, verb_lemma, words};
use crate::transfer::executor::{Affordances, ToolClass};
use crate::transfer::plan::{Action, ActionGroup};
use crate::transfer::scene::{Scene, SceneNode};
use crate::transfer::stages::CoreActivity;

/// Words of a reference activity that are never its nouns.
const STOP_WORDS: &[&str] = &[
    "a", "an", "the", "and", "with", "of", "in", "on", "into", "onto", "some", "for", "to", "from",
    "at", "by",
];

/// The executor action a verb is a form of.
pub(crate) fn action_of(verb: &str) -> Option<Action> {
    Action::parse(verb).or_else(|| Action::parse(&verb_lemma(verb)))
}

/// What G_t must have for an action group; `None` when the group needs nothing.
/// What an action needs (in words) and the test an object of G_t must pass.
pub(crate) type Need = (&'static str, fn(&Affordances) -> bool);

pub(crate) fn need(group: ActionGroup) -> Option<Need> {
    Some(match group {
        ActionGroup::Cook => ("something that heats", |a| a.heats),
        ActionGroup::Cut => ("a cutting tool", |a| a.has_tool(ToolClass::Cutting)),
        ActionGroup::Peel => ("a peeler or a knife", |a| {
            a.has_tool(ToolClass::Peeling) || a.has_tool(ToolClass::Cutting)
        }),
        ActionGroup::Grate => ("a grater", |a| a.has_tool(ToolClass::Grating)),
        ActionGroup::Mash => ("a masher, fork or pestle", |a| {
            a.has_tool(ToolClass::Mashing)
        }),
        ActionGroup::Roll => ("a rolling pin or mat", |a| a.has_tool(ToolClass::Rolling)),
        ActionGroup::Wipe => ("a towel, cloth or sponge", |a| {
            a.has_tool(ToolClass::Wiping)
        }),
        ActionGroup::Wash | ActionGroup::Fill => ("a water source", |a| a.water),
        ActionGroup::Blend => ("something that blends", |a| a.blends),
        _ => return None,
    })
}

pub(crate) fn affordances(node: &SceneNode) -> Affordances {
    Affordances::of(&node.name, node.category, node.initial_state.as_deref())
}

/// True when the words of `name` contain `noun`'s words in a row (singular).
fn names(name: &str, noun: &str) -> bool {
    let n: Vec<String> = words(noun).iter().map(|w| noun_lemma(w)).collect();
    let w: Vec<String> = words(name).iter().map(|w| noun_lemma(w)).collect();
    !n.is_empty() && w.windows(n.len()).any(|win| win == n.as_slice())
}

/// The lexicon class of a name: its class path without the last segment.
fn lexicon_class<'a>(lexicon: &'a Lexicon, name: &str) -> Option<&'a str> {
    let path = lexicon.class_path(name)?;
    path.rsplit_once('/').map(|(class, _)| class)
}

/// Whether `predicted` can be carried out in the pair's target scene, and why not.
pub fn feasibility(
    predicted: &CoreActivity,
    source: &Scene,
    target: &Scene,
    pair: &EvalPair,
    requirements: &TaskRequirements,
    dataset: &Dataset,
) -> Result<(), String> {
    if let Some(group) = action_of(&predicted.verb).map(Action::group) {
        if let Some((what, has)) = need(group) {
            if !target.nodes.iter().any(|n| has(&affordances(n))) {
                return Err(format!("`{}` needs {what}; G_t has none", predicted.verb));
            }
        }
    }
    let noun = predicted.noun.as_str();
    if target.nodes.iter().any(|n| names(&n.name, noun)) {
        return Ok(());
    }
    let named: Vec<&str> = source
        .nodes
        .iter()
        .filter(|n| names(&n.name, noun))
        .map(|n| n.name.as_str())
        .collect();
    let roles: Vec<_> = requirements
        .roles
        .iter()
        .filter(|r| r.source_objects.iter().any(|o| named.contains(&o.as_str())))
        .collect();
    if !roles.is_empty() {
        for role in roles {
            if role
                .candidates(&pair.target_scene, &dataset.lexicon, &dataset.substitutions)
                .is_empty()
            {
                return Err(format!(
                    "`{noun}` fills role `{}`, for which G_t has no acceptable object",
                    role.role
                ));
            }
        }
        return Ok(());
    }
    let classes: Vec<&str> = named
        .iter()
        .filter_map(|n| lexicon_class(&dataset.lexicon, n))
        .collect();
    if !classes.is_empty() {
        let found = target.nodes.iter().any(|n| {
            lexicon_class(&dataset.lexicon, &n.name).is_some_and(|c| classes.contains(&c))
        });
        return if found {
            Ok(())
        } else {
            Err(format!(
                "G_t has no `{noun}` and nothing of its class ({})",
                classes.join(", ")
            ))
        };
    }
    if pair.feasible {
        Ok(())
    } else {
        Err(format!(
            "`{noun}` is no object of G_t, and the task's roles {} have no acceptable object",
            pair.unmet_roles.join(", ")
        ))
    }
}

/// (verb matches, noun matches) of `predicted` against the reference activity text.
pub fn matches_reference(
    predicted: &CoreActivity,
    reference: &str,
    lexicon: &Lexicon,
) -> (bool, bool) {
    let reference_words = words(reference);
    let verb = verb_lemma(&predicted.verb);
    let group = action_of(&predicted.verb).map(Action::group);
    let is_verb_match = |w: &str| {
        verb_lemma(w) == verb || (group.is_some() && action_of(w).map(Action::group) == group)
    };
    let verb_match = reference_words.iter().any(|w| is_verb_match(w));
    // The reference's nouns: its words but stop words, its first word (its verb) and words
    // that are executor actions.
    let nouns: Vec<&str> = reference_words
        .iter()
        .enumerate()
        .filter(|(i, w)| *i > 0 && !STOP_WORDS.contains(&w.as_str()) && action_of(w).is_none())
        .map(|(_, w)| w.as_str())
        .collect();
    let predicted_words = words(&predicted.noun);
    let noun_match = predicted_words.iter().any(|p| {
        let p = noun_lemma(p);
        nouns.iter().any(|n| noun_lemma(n) == p)
    }) || {
        let class = lexicon_class(lexicon, &predicted.noun.to_lowercase());
        class.is_some()
            && nouns.iter().any(|n| {
                lexicon_class(lexicon, n).or_else(|| lexicon_class(lexicon, &noun_lemma(n)))
                    == class
            })
    };
    (verb_match, noun_match)
}

/// Both judgements of one prediction.
pub fn judge_activity(
    predicted: &CoreActivity,
    source: &Scene,
    target: &Scene,
    pair: &EvalPair,
    requirements: &TaskRequirements,
    dataset: &Dataset,
) -> ActivityVerdict {
    let feasible = feasibility(predicted, source, target, pair, requirements, dataset);
    let (verb_match, noun_match) =
        matches_reference(predicted, &requirements.activity, &dataset.lexicon);
    ActivityVerdict {
        predicted: predicted.clone(),
        feasible: feasible.is_ok(),
        infeasible_because: feasible.err(),
        reference: requirements.activity.clone(),
        verb_match,
        noun_match,
    }
}

/// True when `a` names `b` or the other way round (used by tests and the baseline).
pub fn same_object(a: &str, b: &str) -> bool {
    heads(a, b) || heads(b, a)
}
