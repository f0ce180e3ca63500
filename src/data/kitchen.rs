//! What a target kitchen may contain and where its objects may be: the rules the augmentation
//! follows (`build::augment`) and `retask data check` enforces on every pair.
//!
//! - **Fixtures** (appliances and furniture) are the space. A target keeps every fixture of
//!   its base kitchen; the inclusion levels never add or remove one (a kitchen does not lose
//!   its stove because the source kitchen had one, nor gain the source's oven).
//! - **Portable objects** (ingredients, products, tools, containers, and `other` things such as
//!   towels or phones) are what the levels vary. Every ingredient, product, tool and container
//!   of a target is placed in or on something, and never on the building's **structure**
//!   (class `furniture/structure`: floor, door, window). Only `other` things may stand on the
//!   floor (a trash bin, a broom).
//! - A target holds no **person or pet** (`other/person`, `other/pet`): they are not objects of
//!   a space, even when a source video shows one.
//! - A target holds no **generic name** (a vocabulary concept marked `generic`: "vegetables",
//!   "utensils", "seasoning", "meat", ...) except a source object S itself names that way and
//!   that the level adds back: a kitchen holds onions and spoons, not "vegetables" and
//!   "utensils".
//! - **Sampled furniture** comes from the work surfaces and storage of a kitchen
//!   ([`SAMPLED_FURNITURE_CLASSES`]: counter, table, worktable, cabinet, drawer, shelf, pantry,
//!   dish rack) — never a door, window, sink, seat (chair, stool, high chair, couch) or floor.
//! - A target has **no final states**: it is a space before anything happened in it.

use crate::data::lexicon::class_covers;
use crate::data::scene::{GraphProblem, ObjectCategory, Relation, SceneGraph};
use crate::data::vocabulary::ObjectVocabulary;
use std::collections::{BTreeMap, BTreeSet};

/// The building itself: floor, door, window. Nothing portable is placed on it.
pub const STRUCTURE_CLASS: &str = "furniture/structure";

/// The furniture a kitchen sample may add: work surfaces and storage.
pub const SAMPLED_FURNITURE_CLASSES: [&str; 2] = ["furniture/surface", "furniture/storage"];

/// Classes that are never part of a target scene: people and pets.
pub const NOT_IN_TARGETS: [&str; 2] = ["other/person", "other/pet"];

/// Where a portable object goes when its usual place is missing from the target, most
/// preferred first: the work surfaces, then storage.
pub const FALLBACK_CARRIERS: [(Relation, &str); 7] = [
    (Relation::On, "counter"),
    (Relation::On, "worktable"),
    (Relation::On, "table"),
    (Relation::On, "shelf"),
    (Relation::In, "cabinet"),
    (Relation::In, "pantry"),
    (Relation::In, "drawer"),
];

/// Appliances and furniture: the space itself.
pub fn is_fixture(category: ObjectCategory) -> bool {
    matches!(
        category,
        ObjectCategory::Appliance | ObjectCategory::Furniture
    )
}

/// Ingredients, products, tools and containers: each must be placed in a target, and never on
/// the structure.
pub fn must_be_placed(category: ObjectCategory) -> bool {
    matches!(
        category,
        ObjectCategory::Ingredient
            | ObjectCategory::Product
            | ObjectCategory::Tool
            | ObjectCategory::Container
    )
}

/// True for floor, door and window.
pub fn is_structure(class_path: &str) -> bool {
    class_covers(STRUCTURE_CLASS, class_path)
}

/// True for people and pets.
pub fn is_excluded(class_path: &str) -> bool {
    NOT_IN_TARGETS.iter().any(|c| class_covers(c, class_path))
}

/// True for furniture a kitchen sample may add.
pub fn may_sample_furniture(class_path: &str) -> bool {
    SAMPLED_FURNITURE_CLASSES
        .iter()
        .any(|c| class_covers(c, class_path))
}

/// May `carrier` (a class path) carry an object of `category`? Structure carries only `other`
/// things, and only the floor does (nothing hangs on a door or a window).
pub fn may_carry(carrier: &str, category: ObjectCategory) -> bool {
    if !is_structure(carrier) {
        return true;
    }
    category == ObjectCategory::Other && carrier.ends_with("/floor")
}

/// Every way `target` breaks the rules above, given the graph of its base kitchen and the
/// source objects its level added back (the only generic names it may hold). Pointers are
/// relative to the target graph.
pub fn target_problems(
    target: &SceneGraph,
    base: &SceneGraph,
    added_source_objects: &[String],
    vocabulary: &ObjectVocabulary,
) -> Vec<GraphProblem> {
    let mut problems = Vec::new();
    let class_of = |name: &str| vocabulary.concept(name).map(|c| c.class_path.as_str());
    let added: BTreeSet<&str> = added_source_objects.iter().map(String::as_str).collect();
    for (i, node) in target.nodes.iter().enumerate() {
        if node.final_state.is_some() {
            problems.push(GraphProblem {
                pointer: format!("/nodes/{i}/final_state"),
                problem: format!(
                    "`{}` has a final state; a target is a space before the activity",
                    node.id
                ),
            });
        }
        let class = class_of(&node.name).unwrap_or("");
        if is_excluded(class) {
            problems.push(GraphProblem {
                pointer: format!("/nodes/{i}/name"),
                problem: format!("`{}` ({class}) is not an object of a kitchen", node.name),
            });
        }
        let generic = vocabulary.concept(&node.name).is_some_and(|c| c.generic);
        if generic && !added.contains(node.name.as_str()) {
            problems.push(GraphProblem {
                pointer: format!("/nodes/{i}/name"),
                problem: format!(
                    "`{}` is a generic name; a target holds it only as a source object its \
                     level adds back",
                    node.name
                ),
            });
        }
        if must_be_placed(node.category) && target.placement_of(&node.id).is_none() {
            problems.push(GraphProblem {
                pointer: format!("/nodes/{i}"),
                problem: format!(
                    "{} `{}` is not placed; every ingredient, product, tool and container is \
                     in or on something",
                    node.category, node.id
                ),
            });
        }
    }
    for (j, edge) in target.edges.iter().enumerate() {
        let (Some(placed), Some(carrier)) =
            (target.node(edge.placed()), target.node(edge.carrier()))
        else {
            continue; // dangling edges are reported by `SceneGraph::problems`
        };
        let carrier_class = class_of(&carrier.name).unwrap_or("");
        if !may_carry(carrier_class, placed.category) {
            let relation = match edge.relation {
                Relation::Holds => "in",
                r => r.as_str(),
            };
            problems.push(GraphProblem {
                pointer: format!("/edges/{j}"),
                problem: format!(
                    "{} `{}` is {relation} the {}; nothing portable stands on a floor, door or \
                     window",
                    placed.category, placed.id, carrier.name
                ),
            });
        }
    }
    let kept = fixture_counts(target);
    for (name, n) in fixture_counts(base) {
        let have = kept.get(name).copied().unwrap_or(0);
        if have < n {
            problems.push(GraphProblem {
                pointer: "/nodes".into(),
                problem: format!(
                    "the base kitchen has {n} `{name}` but the target {have}; a target keeps \
                     every fixture of its base kitchen"
                ),
            });
        }
    }
    problems
}

/// How many fixtures of each name a graph has.
fn fixture_counts(graph: &SceneGraph) -> BTreeMap<&str, usize> {
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for node in graph.nodes.iter().filter(|n| is_fixture(n.category)) {
        *counts.entry(node.name.as_str()).or_default() += 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floor_carries_only_other_things_and_doors_carry_nothing() {
        let floor = "furniture/structure/floor";
        let door = "furniture/structure/door";
        assert!(may_carry(floor, ObjectCategory::Other));
        assert!(!may_carry(floor, ObjectCategory::Ingredient));
        assert!(!may_carry(floor, ObjectCategory::Tool));
        assert!(!may_carry(door, ObjectCategory::Other));
        assert!(may_carry("furniture/surface/counter", ObjectCategory::Tool));
    }

    #[test]
    fn kitchen_samples_hold_surfaces_and_storage_only() {
        assert!(may_sample_furniture("furniture/surface/table"));
        assert!(may_sample_furniture("furniture/storage/shelf"));
        assert!(!may_sample_furniture("furniture/structure/door"));
        assert!(!may_sample_furniture("furniture/seating/couch"));
        assert!(!may_sample_furniture("furniture/plumbing/sink"));
    }
}
