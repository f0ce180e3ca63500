//! The floor the transfer variants must beat: a trivial rule that needs no model.
//!
//! **Same-parent rule.** Keep S; replace each source object missing from the target by a
//! target object of the same class-path parent (`ingredient/vegetable/allium/onion` missing →
//! any `ingredient/vegetable/allium/*` of the target). A role is filled when one of its source
//! objects is in the target by name, or when some target object of the same parent as a missing
//! one is acceptable for the role (the rule is credited with the best sibling, so the figure is
//! an upper bound of what it achieves). The figure is the share of feasible pairs in which the
//! rule fills every role; `retask data stats` prints it per level, and also over the feasible
//! pairs that *need a substitute* (some role has none of its source objects in the target),
//! where keeping S alone cannot succeed.
//!
//! The judge of the evaluation reads the same roles and classes, so a transfer that does no
//! better than this share has learnt nothing a class-path lookup does not know.

use crate::data::lexicon::Lexicon;
use crate::data::pairs::{EvalPair, LEVELS};
use crate::data::requirements::{RequiredRole, TaskRequirements};
use crate::data::scene::SceneGraph;
use crate::data::substitution::SubstitutionKnowledge;
use crate::data::Dataset;

/// The class-path parent: everything before the last segment.
fn parent(class_path: &str) -> &str {
    class_path.rsplit_once('/').map_or("", |(p, _)| p)
}

/// True when the same-parent rule fills `role` in `target`.
pub fn fills_role(
    role: &RequiredRole,
    target: &SceneGraph,
    lexicon: &Lexicon,
    knowledge: &SubstitutionKnowledge,
) -> bool {
    let classes: Vec<_> = role
        .acceptable
        .iter()
        .filter_map(|id| knowledge.class(id))
        .collect();
    let acceptable = |name: &str| {
        lexicon
            .class_path(name)
            .is_some_and(|path| classes.iter().any(|c| c.admits(path)))
    };
    role.source_objects.iter().any(|source| {
        if target.has_name(source) {
            return acceptable(source);
        }
        let Some(source_parent) = lexicon.class_path(source).map(parent) else {
            return false;
        };
        target.nodes.iter().any(|node| {
            lexicon
                .class_path(&node.name)
                .is_some_and(|p| parent(p) == source_parent)
                && acceptable(&node.name)
        })
    })
}

/// True when the same-parent rule fills every role of `requirements` in `target`.
pub fn fills_every_role(
    requirements: &TaskRequirements,
    target: &SceneGraph,
    lexicon: &Lexicon,
    knowledge: &SubstitutionKnowledge,
) -> bool {
    requirements
        .roles
        .iter()
        .all(|role| fills_role(role, target, lexicon, knowledge))
}

/// True when some role of `requirements` has none of its source objects in `target` by name.
pub fn needs_substitute(requirements: &TaskRequirements, target: &SceneGraph) -> bool {
    requirements
        .roles
        .iter()
        .any(|role| !role.source_objects.iter().any(|s| target.has_name(s)))
}

/// How many feasible pairs the rule fills completely, in total and per level.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FloorFigure {
    /// (level, feasible pairs, pairs the rule fills) for each level.
    pub per_level: Vec<(u8, usize, usize)>,
    /// (feasible pairs that need a substitute, those the rule fills), over all levels.
    pub needing_substitute: (usize, usize),
}

impl FloorFigure {
    /// (feasible, filled) over the levels `keep` selects.
    pub fn total(&self, keep: impl Fn(u8) -> bool) -> (usize, usize) {
        self.per_level
            .iter()
            .filter(|(level, _, _)| keep(*level))
            .fold((0, 0), |(f, r), (_, feasible, filled)| {
                (f + feasible, r + filled)
            })
    }

    /// The share of feasible pairs the rule fills, over all levels.
    pub fn share(&self) -> f64 {
        ratio(self.total(|_| true))
    }

    /// The same share over the levels below 100 % (where something is missing).
    pub fn share_below_full(&self) -> f64 {
        ratio(self.total(|level| level < 100))
    }

    /// The share over the feasible pairs that need a substitute.
    pub fn share_needing_substitute(&self) -> f64 {
        ratio(self.needing_substitute)
    }
}

fn ratio((feasible, filled): (usize, usize)) -> f64 {
    if feasible == 0 {
        0.0
    } else {
        filled as f64 / feasible as f64
    }
}

/// The floor figure over the dataset's feasible pairs.
pub fn floor_figure(dataset: &Dataset) -> FloorFigure {
    let fills = |pair: &EvalPair| {
        dataset
            .requirements
            .get(&pair.source_video)
            .is_some_and(|req| {
                fills_every_role(
                    req,
                    &pair.target_scene,
                    &dataset.lexicon,
                    &dataset.substitutions,
                )
            })
    };
    let mut needing_substitute = (0, 0);
    for pair in dataset.pairs.iter().filter(|p| p.feasible) {
        let needs = dataset
            .requirements
            .get(&pair.source_video)
            .is_some_and(|req| needs_substitute(req, &pair.target_scene));
        if needs {
            needing_substitute.0 += 1;
            needing_substitute.1 += usize::from(fills(pair));
        }
    }
    let per_level = LEVELS
        .iter()
        .map(|&level| {
            let feasible: Vec<&EvalPair> = dataset
                .pairs
                .iter()
                .filter(|p| p.level == level && p.feasible)
                .collect();
            let filled = feasible.iter().filter(|p| fills(p)).count();
            (level, feasible.len(), filled)
        })
        .collect();
    FloorFigure {
        per_level,
        needing_substitute,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::lexicon::LexiconEntry;
    use crate::data::scene::{ObjectCategory, ObjectNode};
    use crate::data::substitution::FunctionalClass;

    fn entry(name: &str, class_path: &str) -> LexiconEntry {
        LexiconEntry {
            name: name.into(),
            category: ObjectCategory::Ingredient,
            class_path: class_path.into(),
            synset: None,
            properties: vec![],
            videos: 1,
        }
    }

    fn scene(names: &[&str]) -> SceneGraph {
        SceneGraph {
            nodes: names
                .iter()
                .map(|n| ObjectNode {
                    id: n.replace(' ', "_"),
                    name: n.to_string(),
                    category: ObjectCategory::Ingredient,
                    initial_state: "raw".into(),
                    final_state: None,
                })
                .collect(),
            edges: vec![],
        }
    }

    #[test]
    fn a_missing_object_is_replaced_only_by_an_acceptable_sibling() {
        let lexicon = Lexicon {
            entries: vec![
                entry("onion", "ingredient/vegetable/allium/onion"),
                entry("leek", "ingredient/vegetable/allium/leek"),
                entry("garlic", "ingredient/vegetable/allium/garlic"),
                entry("carrot", "ingredient/vegetable/root/carrot"),
            ],
        };
        let knowledge = SubstitutionKnowledge {
            classes: vec![FunctionalClass {
                id: "onion_like".into(),
                description: "Onions and leeks.".into(),
                members: vec![
                    "ingredient/vegetable/allium/onion".into(),
                    "ingredient/vegetable/allium/leek".into(),
                ],
            }],
        };
        let role = RequiredRole {
            role: "onion".into(),
            source_objects: vec!["onion".into()],
            acceptable: vec!["onion_like".into()],
        };
        assert!(fills_role(&role, &scene(&["onion"]), &lexicon, &knowledge));
        assert!(fills_role(&role, &scene(&["leek"]), &lexicon, &knowledge));
        // garlic is a sibling but not acceptable; carrot is acceptable nowhere and no sibling
        assert!(!fills_role(
            &role,
            &scene(&["garlic", "carrot"]),
            &lexicon,
            &knowledge
        ));
    }
}
