//! The target-scene augmentation of the paper's "Formulation of Space Pairs in Test Data",
//! under the kitchen rules of [`crate::data::kitchen`].
//!
//! For each evaluation video (the source):
//! 1. the source objects are the objects its action sequence mentions plus every object of its
//!    initial graph, leaving out the products the activity makes (initial state `to_be_made`),
//!    which are not objects of a space. The **portable** ones (everything but appliances and
//!    furniture, and never a person or pet) are what the levels add back;
//! 2. the target starts from the initial graph of another evaluation video (a different
//!    kitchen: never the source itself nor a video of the same Ego4D video group), drawn once
//!    per source. Its fixtures (appliances, furniture) all stay: they are the space. Its
//!    portable objects named like a source object, its own products, people, pets and generic
//!    names are removed (what was placed in a removed object moves up to its carrier), and
//!    every final state is dropped;
//! 3. 2 furniture items (work surfaces and storage only), 30 ingredients and 10 tools are
//!    sampled from the lexicon: one seeded permutation per category and source, taking the
//!    first names that are not already in the stripped base, not a source object, not generic
//!    and not a person or pet. The sample is the same at every level, so what differs between
//!    levels is the added-back share alone (and inclusion and feasibility can only grow with
//!    the level);
//! 4. for each level 0, 20, ..., 100 % that share of the portable source objects, rounded, is
//!    added back, taken from one seeded permutation (so the sets are nested), each placed where
//!    it was in the source when that carrier exists in the target. With fewer than 5 portable
//!    source objects two levels can add the same set; the later one then takes the next names
//!    of the sampling permutations (rotated by one sample per repeat), so the six targets of a
//!    source are always distinct;
//! 5. every ingredient, product, tool and container left without a place, or on the structure,
//!    is placed by the vocabulary's usual place, else on the first of
//!    [`crate::data::kitchen::FALLBACK_CARRIERS`] the target has;
//! 6. the pair stores the inclusion ratio (share of S's objects whose name is in the target)
//!    and feasibility (every required role has an acceptable object in the target).
//!
//! All randomness comes from ChaCha8 generators seeded with SHA-256 of the seed and the source
//! video id, so the pairs are identical bytes for the same inputs and seed.

use crate::data::kitchen::{self, FALLBACK_CARRIERS};
use crate::data::lexicon::{slug, Lexicon};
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
    #[error(
        "pair `{pair}`: `{object}` has no place: the target has no counter, worktable, table, \
         shelf, cabinet, pantry or drawer; give the base kitchen's gold graph one"
    )]
    NoPlace { pair: String, object: String },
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

/// The class path of a name (vocabulary first: it knows every name a graph may use).
fn class_of<'a>(inputs: &'a AugmentInputs, name: &str) -> &'a str {
    inputs
        .vocabulary
        .concept(name)
        .map(|c| c.class_path.as_str())
        .or_else(|| inputs.lexicon.class_path(name))
        .unwrap_or("")
}

fn is_generic(inputs: &AugmentInputs, name: &str) -> bool {
    inputs.vocabulary.concept(name).is_some_and(|c| c.generic)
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
    let portable: Vec<&str> = pool
        .iter()
        .copied()
        .filter(|name| {
            let category = source
                .initial
                .nodes
                .iter()
                .find(|n| n.name == *name)
                .map_or(ObjectCategory::Other, |n| n.category);
            !kitchen::is_fixture(category) && !kitchen::is_excluded(class_of(inputs, name))
        })
        .collect();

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
    let stripped = without_nodes(&base.initial, |node| {
        let class = class_of(inputs, &node.name);
        if kitchen::is_fixture(node.category) {
            return false; // the space stays as it is
        }
        !node.exists_initially()
            || pool.contains(node.name.as_str())
            || kitchen::is_excluded(class)
            || is_generic(inputs, &node.name)
    });

    let mut pool_order = portable.clone();
    pool_order.shuffle(&mut rng);
    let sample_orders: Vec<(usize, Vec<&str>)> = [
        (ObjectCategory::Furniture, SAMPLED_FURNITURE),
        (ObjectCategory::Ingredient, SAMPLED_INGREDIENTS),
        (ObjectCategory::Tool, SAMPLED_TOOLS),
    ]
    .into_iter()
    .map(|(category, count)| {
        let mut names: Vec<&str> = inputs
            .lexicon
            .of_category(category)
            .map(|e| e.name.as_str())
            .filter(|name| {
                let class = class_of(inputs, name);
                !pool.contains(name)
                    && !stripped.has_name(name)
                    && !is_generic(inputs, name)
                    && !kitchen::is_excluded(class)
                    && (category != ObjectCategory::Furniture
                        || kitchen::may_sample_furniture(class))
            })
            .collect();
        names.shuffle(&mut rng);
        (count, names)
    })
    .collect();

    let mut pairs = Vec::with_capacity(LEVELS.len());
    let mut previous_count = None;
    let mut repeat = 0;
    for level in LEVELS {
        let pair_id = EvalPair::id_for(source_id, level);
        let count = (usize::from(level) * pool_order.len() + 50) / 100;
        repeat = if previous_count == Some(count) {
            repeat + 1
        } else {
            0
        };
        previous_count = Some(count);
        let mut added: Vec<&str> = pool_order[..count].to_vec();
        // One sample per category, rotated by one sample per repeated added set.
        let sampled: Vec<Vec<&str>> = sample_orders
            .iter()
            .map(|(want, order)| {
                let skip = if order.is_empty() {
                    0
                } else {
                    (repeat * want) % order.len()
                };
                order
                    .iter()
                    .cycle()
                    .skip(skip)
                    .take((*want).min(order.len()))
                    .copied()
                    .collect()
            })
            .collect();

        let mut scene = stripped.clone();
        // Furniture first, then what stands in or on things: carriers before what they carry.
        for name in &sampled[0] {
            add_lexicon_object(&mut scene, name, inputs);
        }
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
        for name in sampled[1..].iter().flatten() {
            add_lexicon_object(&mut scene, name, inputs);
        }
        settle(&mut scene, inputs).map_err(|object| AugmentError::NoPlace {
            pair: pair_id.clone(),
            object,
        })?;

        let unmet: Vec<String> = requirements
            .unmet_roles(&scene, inputs.lexicon, inputs.substitutions)
            .into_iter()
            .map(String::from)
            .collect();
        let mut added_sorted: Vec<String> = added.iter().map(|n| n.to_string()).collect();
        added_sorted.sort();
        pairs.push(EvalPair {
            pair_id,
            source_video: source_id.to_string(),
            target_base_video: base_id.clone(),
            level,
            inclusion_ratio: inclusion_ratio(&sequence_objects, &scene),
            target_scene: scene,
            source_objects: pool.iter().map(|n| n.to_string()).collect(),
            added_source_objects: added_sorted,
            sampled_objects: sampled.iter().flatten().map(|n| n.to_string()).collect(),
            sequence_objects: sequence_objects.clone(),
            feasible: unmet.is_empty(),
            unmet_roles: unmet,
        });
    }
    Ok(pairs)
}

/// Containers and tools are added before what they may hold.
fn carrier_rank(category: ObjectCategory) -> u8 {
    match category {
        ObjectCategory::Furniture => 0,
        ObjectCategory::Appliance => 1,
        ObjectCategory::Container | ObjectCategory::Tool => 2,
        _ => 3,
    }
}

/// A copy of `graph` without final states and without the nodes `remove` selects; what was
/// placed in a removed node is placed in that node's own carrier when it survives, else left
/// unplaced.
pub fn without_nodes<'g>(
    graph: &'g SceneGraph,
    remove: impl Fn(&ObjectNode) -> bool,
) -> SceneGraph {
    let removed: BTreeSet<&str> = graph
        .nodes
        .iter()
        .filter(|n| remove(n))
        .map(|n| n.id.as_str())
        .collect();
    let nodes: Vec<ObjectNode> = graph
        .nodes
        .iter()
        .filter(|n| !removed.contains(n.id.as_str()))
        .map(|n| ObjectNode {
            final_state: None,
            ..n.clone()
        })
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

/// Where node `id` (named `name`, of `category`) goes when it has no place: the vocabulary's
/// usual place if the target has it and it may carry the object, else the first fallback
/// carrier the target has. Fixtures stand on their own (`None`); so do `other` things whose
/// usual place is the floor when the target lists no floor.
fn usual_place(
    scene: &SceneGraph,
    id: &str,
    name: &str,
    category: ObjectCategory,
    inputs: &AugmentInputs,
) -> Option<(Relation, String)> {
    if kitchen::is_fixture(category) {
        return None;
    }
    let usual = inputs
        .vocabulary
        .concept(name)
        .and_then(|c| inputs.vocabulary.place_of(c));
    if let Some(place) = usual {
        if let Some(carrier) = id_of(scene, &place.carrier).filter(|c| *c != id) {
            if kitchen::may_carry(class_of(inputs, &place.carrier), category) {
                return Some((place.relation, carrier.to_string()));
            }
        } else if category == ObjectCategory::Other
            && kitchen::is_structure(class_of(inputs, &place.carrier))
        {
            return None;
        }
    }
    FALLBACK_CARRIERS.iter().find_map(|(relation, carrier)| {
        id_of(scene, carrier)
            .filter(|c| *c != id)
            .map(|c| (*relation, c.to_string()))
    })
}

fn carrier_name<'s>(scene: &'s SceneGraph, id: &str) -> &'s str {
    scene.node(id).map_or("", |n| n.name.as_str())
}

/// Places every ingredient, product, tool and container that has no place or stands on the
/// structure, in node order; `Err` names an object that cannot be placed anywhere.
fn settle(scene: &mut SceneGraph, inputs: &AugmentInputs) -> Result<(), String> {
    for i in 0..scene.nodes.len() {
        let node = &scene.nodes[i];
        if !kitchen::must_be_placed(node.category) {
            continue;
        }
        let current = scene
            .placement_of(&node.id)
            .map(|e| e.carrier().to_string());
        let misplaced = match &current {
            None => true,
            Some(carrier) => !kitchen::may_carry(
                class_of(inputs, carrier_name(scene, carrier)),
                node.category,
            ),
        };
        if !misplaced {
            continue;
        }
        let (id, name, category) = (node.id.clone(), node.name.clone(), node.category);
        let (relation, carrier) =
            usual_place(scene, &id, &name, category, inputs).ok_or_else(|| name.clone())?;
        scene.edges.retain(|e| e.placed() != id);
        scene.edges.push(Edge {
            from: id,
            relation,
            to: carrier,
        });
    }
    Ok(())
}

/// Adds source object `name` to the target: same category and initial state as in the source,
/// placed where it was there if that carrier exists in the target and may carry it, else
/// where [`settle`] puts it.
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
        final_state: None,
    });
    let source_place = source.initial.placement_of(&node.id).and_then(|edge| {
        let carrier_name = &source.initial.node(edge.carrier())?.name;
        if !kitchen::may_carry(class_of(inputs, carrier_name), node.category) {
            return None;
        }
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
    let placement = source_place.or_else(|| {
        usual_place(scene, &id, name, node.category, inputs).map(|(relation, to)| Edge {
            from: id.clone(),
            relation,
            to,
        })
    });
    scene.edges.extend(placement);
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
        initial_state: state,
        final_state: None,
    });
    if let Some((relation, to)) = usual_place(scene, &id, name, entry.category, inputs) {
        scene.edges.push(Edge {
            from: id,
            relation,
            to,
        });
    }
}
