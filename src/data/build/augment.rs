//! The target-scene augmentation of the paper's "Formulation of Space Pairs in Test Data".
//!
//! For each evaluation video (the source):
//! 1. the source objects are the objects its action sequence mentions plus every object of its
//!    initial graph, leaving out the products the activity makes (initial state `to_be_made`),
//!    which are not objects of a space;
//! 2. the target starts from the initial graph of another evaluation video (a different
//!    kitchen: never the source itself nor a video of the same Ego4D video group), drawn once
//!    per source, with every source object and that video's own products removed by name (objects that were placed in a
//!    removed one move up to its carrier, or become unplaced);
//! 3. for each level 0, 20, ..., 100 % that share of the source objects, rounded, is added back,
//!    taken from one seeded permutation of the source objects (so the sets are nested across
//!    levels), each placed where it was in the source when that carrier exists in the target;
//! 4. 30 ingredients, 10 tools and 2 furniture items are sampled from the lexicon: one seeded
//!    permutation per category and source, each level taking the first names not already in the
//!    target (so what differs between levels is the added-back share, and inclusion can only
//!    grow with the level);
//! 5. the pair stores the inclusion ratio (share of S's objects whose name is in the target)
//!    and feasibility (every required role has an acceptable object in the target).
//!
//! All randomness comes from ChaCha8 generators seeded with SHA-256 of the seed and the source
//! video id, so the pairs are identical bytes for the same inputs and seed.

use crate::data::lexicon::{class_covers, slug, Lexicon};
use crate::data::pairs::{
    inclusion_ratio, EvalPair, LEVELS, SAMPLED_FURNITURE, SAMPLED_INGREDIENTS, SAMPLED_TOOLS,
};
use crate::data::requirements::TaskRequirements;
use crate::data::scene::{
    Edge, ObjectCategory, ObjectNode, Relation, SceneGraph, SpatialAnnotation,
};
use crate::data::substitution::SubstitutionKnowledge;
use crate::data::vocabulary::ObjectVocabulary;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};

/// Everything the augmentation reads.
pub struct AugmentInputs<'a> {
    /// Evaluation video ids, in split order.
    pub eval: &'a [String],
    /// The annotation used for each video (gold where there is one).
    pub annotations: &'a BTreeMap<String, &'a SpatialAnnotation>,
    pub requirements: &'a BTreeMap<String, TaskRequirements>,
    pub lexicon: &'a Lexicon,
    pub vocabulary: &'a ObjectVocabulary,
    pub substitutions: &'a SubstitutionKnowledge,
    /// Ego4D video group of a video, where the source release lists one.
    pub video_groups: &'a BTreeMap<String, usize>,
    pub seed: u64,
}

/// Why pairs could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AugmentError {
    #[error("evaluation video `{0}` has no spatial annotation")]
    MissingAnnotation(String),
    #[error("evaluation video `{0}` has no task requirements (write data/requirements/{0}.json)")]
    MissingRequirements(String),
    #[error("evaluation video `{0}` has no other kitchen to pair with")]
    NoTarget(String),
}

fn rng_for(seed: u64, purpose: &str, video_id: &str) -> ChaCha8Rng {
    let digest: [u8; 32] = Sha256::digest(format!("{purpose}:{seed}:{video_id}")).into();
    ChaCha8Rng::from_seed(digest)
}

/// Builds the 6 pairs of every evaluation video, in split order then level order.
pub fn build_pairs(inputs: &AugmentInputs) -> Result<Vec<EvalPair>, AugmentError> {
    let mut pairs = Vec::with_capacity(inputs.eval.len() * LEVELS.len());
    for source_id in inputs.eval {
        pairs.extend(pairs_for(inputs, source_id)?);
    }
    Ok(pairs)
}

fn pairs_for(inputs: &AugmentInputs, source_id: &str) -> Result<Vec<EvalPair>, AugmentError> {
    let source = *inputs
        .annotations
        .get(source_id)
        .ok_or_else(|| AugmentError::MissingAnnotation(source_id.into()))?;
    let requirements = inputs
        .requirements
        .get(source_id)
        .ok_or_else(|| AugmentError::MissingRequirements(source_id.into()))?;
    let mut rng = rng_for(inputs.seed, "pairs", source_id);

    // Products the activity makes (`to_be_made`) are not objects of a space.
    let sequence_objects: Vec<String> = source
        .sequence_object_names_existing()
        .into_iter()
        .map(String::from)
        .collect();
    let pool: BTreeSet<&str> = source.existing_object_names();

    let group = inputs.video_groups.get(source_id);
    let targets: Vec<&String> = inputs
        .eval
        .iter()
        .filter(|id| id.as_str() != source_id)
        .filter(|id| group.is_none() || inputs.video_groups.get(id.as_str()) != group)
        .collect();
    if targets.is_empty() {
        return Err(AugmentError::NoTarget(source_id.into()));
    }
    let base_id = targets[rng.random_range(0..targets.len())].clone();
    let base = inputs
        .annotations
        .get(&base_id)
        .ok_or_else(|| AugmentError::MissingAnnotation(base_id.clone()))?;
    let mut remove = pool.clone();
    remove.extend(
        base.initial
            .nodes
            .iter()
            .filter(|n| !n.exists_initially())
            .map(|n| n.name.as_str()),
    );
    let stripped = without_names(&base.initial, &remove);

    let mut pool_order: Vec<&str> = pool.iter().copied().collect();
    pool_order.shuffle(&mut rng);
    let mut sample_orders: Vec<(ObjectCategory, usize, Vec<&str>)> = [
        (ObjectCategory::Ingredient, SAMPLED_INGREDIENTS),
        (ObjectCategory::Tool, SAMPLED_TOOLS),
        (ObjectCategory::Furniture, SAMPLED_FURNITURE),
    ]
    .into_iter()
    .map(|(category, count)| {
        let mut names: Vec<&str> = inputs
            .lexicon
            .of_category(category)
            .map(|e| e.name.as_str())
            .collect();
        names.shuffle(&mut rng);
        (category, count, names)
    })
    .collect();

    let mut pairs = Vec::with_capacity(LEVELS.len());
    for level in LEVELS {
        let count = (usize::from(level) * pool_order.len() + 50) / 100;
        let mut added: Vec<&str> = pool_order[..count].to_vec();
        let mut scene = stripped.clone();
        // Carriers first, so that what goes in or on them finds them.
        added.sort_by_key(|name| {
            let rank = source
                .initial
                .nodes
                .iter()
                .find(|n| n.name == *name)
                .map_or(ObjectCategory::Other, |n| n.category);
            (carrier_rank(rank), *name)
        });
        for name in &added {
            add_source_object(&mut scene, source, name, inputs);
        }
        let mut sampled: Vec<String> = Vec::new();
        let mut sampled_by_category: Vec<Vec<&str>> = Vec::new();
        for (_, want, order) in &mut sample_orders {
            let picked: Vec<&str> = order
                .iter()
                .copied()
                .filter(|name| !scene.has_name(name))
                .take(*want)
                .collect();
            sampled.extend(picked.iter().map(|n| n.to_string()));
            sampled_by_category.push(picked);
        }
        // Furniture goes in first so that sampled ingredients and tools can be placed on it.
        for name in sampled_by_category.iter().rev().flatten() {
            add_lexicon_object(&mut scene, name, inputs);
        }
        let unmet: Vec<String> = requirements
            .unmet_roles(&scene, inputs.lexicon, inputs.substitutions)
            .into_iter()
            .map(String::from)
            .collect();
        let mut added_sorted: Vec<String> = added.iter().map(|n| n.to_string()).collect();
        added_sorted.sort();
        pairs.push(EvalPair {
            pair_id: EvalPair::id_for(source_id, level),
            source_video: source_id.to_string(),
            target_base_video: base_id.clone(),
            level,
            inclusion_ratio: inclusion_ratio(&sequence_objects, &scene),
            target_scene: scene,
            source_objects: pool.iter().map(|n| n.to_string()).collect(),
            added_source_objects: added_sorted,
            sampled_objects: sampled,
            sequence_objects: sequence_objects.clone(),
            feasible: unmet.is_empty(),
            unmet_roles: unmet,
        });
    }
    Ok(pairs)
}

/// Furniture and appliances are added before what they carry.
fn carrier_rank(category: ObjectCategory) -> u8 {
    match category {
        ObjectCategory::Furniture => 0,
        ObjectCategory::Appliance => 1,
        ObjectCategory::Container | ObjectCategory::Tool => 2,
        _ => 3,
    }
}

/// A copy of `graph` without the nodes named in `names`; what was placed in a removed node is
/// placed in that node's own carrier when it survives, else left unplaced.
pub fn without_names<'g>(graph: &'g SceneGraph, names: &BTreeSet<&str>) -> SceneGraph {
    let removed: BTreeSet<&str> = graph
        .nodes
        .iter()
        .filter(|n| names.contains(n.name.as_str()))
        .map(|n| n.id.as_str())
        .collect();
    let nodes: Vec<ObjectNode> = graph
        .nodes
        .iter()
        .filter(|n| !removed.contains(n.id.as_str()))
        .cloned()
        .collect();
    let surviving_carrier = |mut id: &'g str| -> Option<(Relation, String)> {
        // Walk up from a removed carrier to the first surviving one.
        loop {
            let edge = graph.placement_of(id)?;
            if !removed.contains(edge.carrier()) {
                let relation = match edge.relation {
                    Relation::Holds => Relation::In,
                    r => r,
                };
                return Some((relation, edge.carrier().to_string()));
            }
            id = edge.carrier();
        }
    };
    let mut edges = Vec::new();
    for edge in &graph.edges {
        if removed.contains(edge.placed()) {
            continue;
        }
        if !removed.contains(edge.carrier()) {
            edges.push(edge.clone());
        } else if let Some((relation, carrier)) = surviving_carrier(edge.carrier()) {
            edges.push(Edge {
                from: edge.placed().to_string(),
                relation,
                to: carrier,
            });
        }
    }
    SceneGraph { nodes, edges }
}

/// A node id for `name` that is free in `scene`.
fn free_id(scene: &SceneGraph, name: &str) -> String {
    let base = slug(name);
    if scene.node(&base).is_none() {
        return base;
    }
    (2..)
        .map(|i| format!("{base}_{i}"))
        .find(|id| scene.node(id).is_none())
        .expect("some suffix is free")
}

/// The id of a node named `name`, if the scene has one.
fn id_of<'s>(scene: &'s SceneGraph, name: &str) -> Option<&'s str> {
    scene
        .nodes
        .iter()
        .find(|n| n.name == name)
        .map(|n| n.id.as_str())
}

/// A surface to put things on when their usual place is missing: the counter, else any
/// furniture surface.
fn fallback_surface(scene: &SceneGraph, inputs: &AugmentInputs) -> Option<String> {
    id_of(scene, "counter").map(String::from).or_else(|| {
        scene
            .nodes
            .iter()
            .find(|n| {
                inputs
                    .lexicon
                    .class_path(&n.name)
                    .is_some_and(|p| class_covers("furniture/surface", p))
            })
            .map(|n| n.id.clone())
    })
}

/// Places node `id` by the vocabulary's usual place of `name`, falling back to a surface.
fn place_by_vocabulary(scene: &mut SceneGraph, id: &str, name: &str, inputs: &AugmentInputs) {
    let usual = inputs
        .vocabulary
        .concept(name)
        .and_then(|c| inputs.vocabulary.place_of(c))
        .and_then(|place| {
            id_of(scene, &place.carrier).map(|carrier| (place.relation, carrier.to_string()))
        });
    let is_root_kind = matches!(
        inputs.vocabulary.concept(name).and_then(|c| c.category()),
        Some(ObjectCategory::Furniture | ObjectCategory::Appliance)
    );
    let placement = match usual {
        Some(p) => Some(p),
        None if is_root_kind => None,
        None => fallback_surface(scene, inputs).map(|s| (Relation::On, s)),
    };
    if let Some((relation, carrier)) = placement.filter(|(_, c)| c != id) {
        scene.edges.push(Edge {
            from: id.to_string(),
            relation,
            to: carrier,
        });
    }
}

/// Adds source object `name` to the target: same category and initial state as in the source,
/// placed where it was there if that carrier exists in the target, else by the vocabulary.
fn add_source_object(
    scene: &mut SceneGraph,
    source: &SpatialAnnotation,
    name: &str,
    inputs: &AugmentInputs,
) {
    let Some(node) = source.initial.nodes.iter().find(|n| n.name == name) else {
        // Mentioned by S but absent from the graph cannot happen in a checked dataset; the
        // lexicon still knows the object, so add it the way sampled objects are added.
        add_lexicon_object(scene, name, inputs);
        return;
    };
    let id = free_id(scene, name);
    scene.nodes.push(ObjectNode {
        id: id.clone(),
        name: name.to_string(),
        category: node.category,
        initial_state: node.initial_state.clone(),
        final_state: node.initial_state.clone(),
    });
    let source_place = source.initial.placement_of(&node.id).and_then(|edge| {
        let carrier_name = &source.initial.node(edge.carrier())?.name;
        let carrier = id_of(scene, carrier_name)?.to_string();
        Some(match edge.relation {
            Relation::Holds => Edge {
                from: carrier,
                relation: Relation::Holds,
                to: id.clone(),
            },
            relation => Edge {
                from: id.clone(),
                relation,
                to: carrier,
            },
        })
    });
    match source_place {
        Some(edge) => scene.edges.push(edge),
        None => place_by_vocabulary(scene, &id, name, inputs),
    }
}

/// Adds a lexicon object (a sampled one) in its usual initial state and place.
fn add_lexicon_object(scene: &mut SceneGraph, name: &str, inputs: &AugmentInputs) {
    let Some(entry) = inputs.lexicon.get(name) else {
        return;
    };
    let state = inputs
        .vocabulary
        .concept(name)
        .map_or("present", |c| inputs.vocabulary.initial_state_of(c))
        .to_string();
    let id = free_id(scene, name);
    scene.nodes.push(ObjectNode {
        id: id.clone(),
        name: name.to_string(),
        category: entry.category,
        initial_state: state.clone(),
        final_state: state,
    });
    place_by_vocabulary(scene, &id, name, inputs);
}
