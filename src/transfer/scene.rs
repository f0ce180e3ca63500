//! Scenes as the transfer pipeline reads them: the objects of a space and where they are.
//!
//! This is the dataset's [`SceneGraph`] made lenient for scenes people write by hand: any id
//! scheme, object names outside the lexicon, and a category or state that may be missing (an
//! object of unknown category is still an object). Edges are the dataset's placement edges,
//! read as sentences: `tomato in fridge`, `cutting_board on counter`, `jar holds salt`.
//!
//! A scene is checked before any stage sees it ([`Scene::problems`]): unique non-empty ids,
//! edges between known ids, one place per object, no placement cycles. Problems carry a JSON
//! pointer relative to the scene so the caller can name the file and the field.

use crate::data::scene::{Edge, ObjectCategory, SceneGraph};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// One object of a space.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneNode {
    /// Unique within its scene; any non-empty string (`pan_1`, `obj-17`, `Pan`).
    pub id: String,
    /// What the object is, in plain words ("frying pan"). Need not be a lexicon name.
    pub name: String,
    /// The coarse kind of the object, when known; absent means unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub category: Option<ObjectCategory>,
    /// State before the activity ("raw", "closed", "off"), when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_state: Option<String>,
    /// State at the end of the source activity. Only meaningful in a source scene, which
    /// records a demonstration; a target scene is a space before anything happened in it and
    /// is refused when it carries one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_state: Option<String>,
}

impl SceneNode {
    /// An object known only by its id, as a hand-written scene may give it: named after the
    /// id (`frying_pan` is "frying pan"), category and states unknown.
    pub fn from_id(id: impl Into<String>) -> SceneNode {
        let id = id.into();
        SceneNode {
            name: id.replace('_', " "),
            id,
            category: None,
            initial_state: None,
            final_state: None,
        }
    }
}

/// A scene graph: objects and their placements.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub nodes: Vec<SceneNode>,
    #[serde(default)]
    pub edges: Vec<Edge>,
}

/// A structural problem of a scene, located by a JSON pointer relative to the scene.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneProblem {
    /// JSON pointer relative to the scene, e.g. `/edges/3/to`.
    pub pointer: String,
    pub problem: String,
}

impl From<&SceneGraph> for Scene {
    fn from(graph: &SceneGraph) -> Scene {
        Scene {
            nodes: graph
                .nodes
                .iter()
                .map(|n| SceneNode {
                    id: n.id.clone(),
                    name: n.name.clone(),
                    category: Some(n.category),
                    initial_state: Some(n.initial_state.clone()),
                    final_state: n.final_state.clone(),
                })
                .collect(),
            edges: graph.edges.clone(),
        }
    }
}

impl Scene {
    /// The node with this id.
    pub fn node(&self, id: &str) -> Option<&SceneNode> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// The node ids, in node order.
    pub fn ids(&self) -> impl Iterator<Item = &str> {
        self.nodes.iter().map(|n| n.id.as_str())
    }

    /// The distinct object names, sorted.
    pub fn names(&self) -> BTreeSet<&str> {
        self.nodes.iter().map(|n| n.name.as_str()).collect()
    }

    /// True when some node has this name.
    pub fn has_name(&self, name: &str) -> bool {
        self.nodes.iter().any(|n| n.name == name)
    }

    /// The edge that places `id` (at most one in a sound scene).
    pub fn placement_of(&self, id: &str) -> Option<&Edge> {
        self.edges.iter().find(|e| e.placed() == id)
    }

    /// The same scene without final states: what a target space looks like before the
    /// activity.
    pub fn initial_only(&self) -> Scene {
        let mut scene = self.clone();
        for node in &mut scene.nodes {
            node.final_state = None;
        }
        scene
    }

    /// Empty or duplicate ids, empty names, edges to unknown ids or to themselves, objects
    /// placed twice and placement cycles. An empty list means the scene is sound.
    pub fn problems(&self) -> Vec<SceneProblem> {
        let mut problems = Vec::new();
        let mut first_index: BTreeMap<&str, usize> = BTreeMap::new();
        for (i, node) in self.nodes.iter().enumerate() {
            if node.id.trim().is_empty() {
                problems.push(SceneProblem {
                    pointer: format!("/nodes/{i}/id"),
                    problem: "empty id: every object needs a non-empty `id`".into(),
                });
                continue;
            }
            if node.name.trim().is_empty() {
                problems.push(SceneProblem {
                    pointer: format!("/nodes/{i}/name"),
                    problem: format!("object `{}` has an empty `name`", node.id),
                });
            }
            if let Some(&first) = first_index.get(node.id.as_str()) {
                problems.push(SceneProblem {
                    pointer: format!("/nodes/{i}/id"),
                    problem: format!(
                        "id `{}` is used twice (first by /nodes/{first}); give each object its \
                         own id",
                        node.id
                    ),
                });
            } else {
                first_index.insert(&node.id, i);
            }
        }
        let mut placed_by: BTreeMap<&str, usize> = BTreeMap::new();
        for (i, edge) in self.edges.iter().enumerate() {
            for (field, id) in [("from", &edge.from), ("to", &edge.to)] {
                if !first_index.contains_key(id.as_str()) {
                    problems.push(SceneProblem {
                        pointer: format!("/edges/{i}/{field}"),
                        problem: format!(
                            "edge to an unknown id: `{id}` is not the id of an object of this \
                             scene"
                        ),
                    });
                }
            }
            if edge.from == edge.to {
                problems.push(SceneProblem {
                    pointer: format!("/edges/{i}"),
                    problem: format!("edge relates `{}` to itself", edge.from),
                });
                continue;
            }
            if let Some(&first) = placed_by.get(edge.placed()) {
                problems.push(SceneProblem {
                    pointer: format!("/edges/{i}"),
                    problem: format!(
                        "`{}` is placed twice (also by /edges/{first}); an object has one place",
                        edge.placed()
                    ),
                });
            } else {
                placed_by.insert(edge.placed(), i);
            }
        }
        problems.extend(self.cycle_problems());
        problems
    }

    /// Placement cycles (`a in b`, `b in a`) make "where is it" unanswerable; each cycle is
    /// reported once, at the edge that closes it.
    fn cycle_problems(&self) -> Vec<SceneProblem> {
        // Parent of each placed object, by the first edge that places it (a second one is
        // already a problem of its own).
        let mut parent: BTreeMap<&str, (&str, usize)> = BTreeMap::new();
        for (i, e) in self.edges.iter().enumerate() {
            if e.from != e.to {
                parent.entry(e.placed()).or_insert((e.carrier(), i));
            }
        }
        let mut reported: BTreeSet<&str> = BTreeSet::new();
        let mut problems = Vec::new();
        for &start in parent.keys() {
            let mut path = vec![start];
            let mut current = start;
            while let Some(&(next, edge)) = parent.get(current) {
                if let Some(at) = path.iter().position(|&p| p == next) {
                    let cycle = &path[at..];
                    if cycle.iter().all(|id| reported.insert(id)) {
                        let mut names: Vec<&str> = cycle.to_vec();
                        names.push(next);
                        problems.push(SceneProblem {
                            pointer: format!("/edges/{edge}"),
                            problem: format!(
                                "cyclic containment: {}; an object cannot be inside or on \
                                 itself",
                                names.join(" → ")
                            ),
                        });
                    }
                    break;
                }
                path.push(next);
                current = next;
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::scene::Relation;

    fn node(id: &str) -> SceneNode {
        SceneNode::from_id(id)
    }

    fn edge(from: &str, relation: Relation, to: &str) -> Edge {
        Edge::new(from, relation, to)
    }

    #[test]
    fn a_sound_scene_has_no_problems() {
        let scene = Scene {
            nodes: vec![node("fridge"), node("milk"), node("jar"), node("salt")],
            edges: vec![
                edge("milk", Relation::In, "fridge"),
                edge("jar", Relation::Holds, "salt"),
            ],
        };
        assert_eq!(scene.problems(), vec![]);
    }

    #[test]
    fn each_structural_problem_is_located() {
        let scene = Scene {
            nodes: vec![node("a"), node("b"), node("a"), node("c")],
            edges: vec![
                edge("a", Relation::In, "zzz"),
                edge("b", Relation::On, "b"),
                edge("c", Relation::On, "a"),
                edge("c", Relation::In, "b"),
            ],
        };
        let problems = scene.problems();
        let at: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(at, ["/nodes/2/id", "/edges/0/to", "/edges/1", "/edges/3"]);
        assert!(problems[0].problem.contains("used twice"));
        assert!(problems[1].problem.contains("unknown id: `zzz`"));
        assert!(problems[3].problem.contains("placed twice"));
    }

    #[test]
    fn a_containment_cycle_is_reported_once() {
        let scene = Scene {
            nodes: vec![node("box"), node("bag"), node("cup"), node("table")],
            edges: vec![
                edge("box", Relation::In, "bag"),
                edge("bag", Relation::In, "cup"),
                edge("cup", Relation::In, "box"),
                edge("table", Relation::Holds, "box"),
            ],
        };
        let problems = scene.problems();
        // `box` is placed twice (in bag, held by table) and the three form a cycle.
        let cycles: Vec<_> = problems
            .iter()
            .filter(|p| p.problem.starts_with("cyclic"))
            .collect();
        assert_eq!(cycles.len(), 1, "{problems:?}");
        // Reported once, walked from the first placed id in order: bag → cup → box → bag.
        assert!(
            cycles[0].problem.contains("bag → cup → box → bag"),
            "{cycles:?}"
        );
    }

    #[test]
    fn dataset_graphs_convert_with_their_categories_and_states() {
        let dataset = crate::data::Dataset::load_default().unwrap();
        let pair = &dataset.pairs[0];
        let scene = Scene::from(&pair.target_scene);
        assert_eq!(scene.nodes.len(), pair.target_scene.nodes.len());
        assert!(scene.nodes.iter().all(|n| n.category.is_some()));
        assert_eq!(scene.problems(), vec![]);
        assert!(scene
            .initial_only()
            .nodes
            .iter()
            .all(|n| n.final_state.is_none()));
    }
}
