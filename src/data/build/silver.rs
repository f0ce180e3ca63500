//! The silver scene-graph builder: from a record's step texts, the object vocabulary and its
//! placement and verb rules to a [`SpatialAnnotation`]. Deterministic and fast; run by
//! `retask data build` for every video.
//!
//! For one video it
//! 1. finds the objects and verbs every step and sub-step text mentions (longest match against
//!    the vocabulary's surface forms; a word that is both is read as a verb at the start of a
//!    clause and as an object elsewhere);
//! 2. adds the tools the verbs imply when the text names none of their kind (frying implies a
//!    frying pan and a stove), preferring an object of the same kind that the video mentions
//!    elsewhere (a video that fries in a wok gets no extra frying pan);
//! 3. makes one node per object; products named first with a creating verb ("make dough") or
//!    that are dishes start as `to_be_made` and have no place; everything else is placed where
//!    the text says it comes from ("take milk from the fridge"), else where the vocabulary says
//!    it is usually kept, adding the place (fridge, drawer, counter) as a node when needed;
//!    "<container> of <ingredient>" becomes a `holds` edge;
//! 4. walks the sub-steps in time order and records participants, state changes (verb result
//!    states for the ingredients and products a verb acts on, `used` or `clean` for the tools
//!    and containers, on/off for appliances) and new placements (moving verbs with a
//!    destination after in/into/to/on/onto, or an implied destination);
//! 5. takes each node's final state from the last change.

use crate::data::build::text::{tokens, PhraseIndex};
use crate::data::goalstep::GoalStepRecord;
use crate::data::lexicon::{class_covers, slug};
use crate::data::scene::{
    Edge, GraphChange, ObjectCategory, ObjectNode, Relation, SceneGraph, SpatialAnnotation,
    StateChange, Tier,
};
use crate::data::vocabulary::{ObjectConcept, ObjectVocabulary, VerbRule};
use crate::data::DataError;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

/// Class prefixes of things one puts objects *on* rather than *in* when a text says "to".
const SURFACES: &[&str] = &[
    "furniture/surface",
    "furniture/structure/floor",
    "container/vessel/plate",
    "tool/cutting/cutting_board",
    "tool/cookware/griddle",
    "tool/cookware/baking_tray",
    "tool/baking/cooling_rack",
    "tool/baking/rolling_mat",
    "tool/baking/pizza_peel",
    "appliance/heat/stovetop",
];

/// Verb result states that mean "washed": tools and containers they act on become clean.
const CLEAN_STATES: &[&str] = &["washed", "clean"];

/// A preposition that says where something goes or comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Preposition {
    Into,
    Onto,
    To,
    From,
    /// "with", "using": names an instrument, not a destination.
    With,
}

impl Preposition {
    fn parse(word: &str) -> Option<Preposition> {
        Some(match word {
            "in" | "into" | "inside" => Preposition::Into,
            "on" | "onto" | "over" => Preposition::Onto,
            "to" => Preposition::To,
            "from" => Preposition::From,
            "with" | "using" => Preposition::With,
            _ => return None,
        })
    }
}

/// One recognised piece of a text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Piece {
    Object(usize),
    Verb(usize),
    Preposition(Preposition),
    Of,
    Word,
}

/// The objects, verbs and prepositions of one text, in order.
#[derive(Debug, Clone, Default)]
struct Analysis {
    pieces: Vec<Piece>,
}

impl Analysis {
    /// Distinct concepts in order of mention.
    fn objects(&self) -> Vec<usize> {
        let mut seen = BTreeSet::new();
        self.pieces
            .iter()
            .filter_map(|p| match p {
                Piece::Object(c) if seen.insert(*c) => Some(*c),
                _ => None,
            })
            .collect()
    }

    fn verbs(&self) -> Vec<usize> {
        let mut seen = BTreeSet::new();
        self.pieces
            .iter()
            .filter_map(|p| match p {
                Piece::Verb(v) if seen.insert(*v) => Some(*v),
                _ => None,
            })
            .collect()
    }

    /// Objects before the first directional preposition that follows an object, the
    /// preposition, and the first object after it.
    fn direction(&self, wanted: &[Preposition]) -> Option<(Vec<usize>, Preposition, usize)> {
        let mut before = Vec::new();
        for (i, piece) in self.pieces.iter().enumerate() {
            match piece {
                Piece::Object(c) if !before.contains(c) => before.push(*c),
                Piece::Preposition(p) if wanted.contains(p) && !before.is_empty() => {
                    let target = self.pieces[i + 1..].iter().find_map(|q| match q {
                        Piece::Object(c) => Some(*c),
                        _ => None,
                    })?;
                    before.retain(|c| *c != target);
                    return Some((before, *p, target));
                }
                _ => {}
            }
        }
        None
    }

    /// The objects a verb acts on: those before the first preposition that follows an object
    /// ("fry onions in the pan" acts on the onions), else all objects.
    fn direct_objects(&self) -> Vec<usize> {
        let mut seen = BTreeSet::new();
        let mut objects = Vec::new();
        for piece in &self.pieces {
            match piece {
                Piece::Object(c) if seen.insert(*c) => objects.push(*c),
                Piece::Preposition(_) if !objects.is_empty() => return objects,
                _ => {}
            }
        }
        objects
    }

    /// "<a> of <b>" pairs: a container and what it holds.
    fn of_pairs(&self) -> Vec<(usize, usize)> {
        self.pieces
            .windows(3)
            .filter_map(|w| match w {
                [Piece::Object(a), Piece::Of, Piece::Object(b)] => Some((*a, *b)),
                _ => None,
            })
            .collect()
    }
}

/// Where an object starts, as the builder decides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PlaceHint {
    relation: Relation,
    carrier: usize,
}

/// The builder, with the vocabulary indexed for matching.
pub struct SilverBuilder<'v> {
    vocabulary: &'v ObjectVocabulary,
    objects: PhraseIndex<usize>,
    verbs: PhraseIndex<usize>,
    by_name: HashMap<&'v str, usize>,
}

/// One unit of change: a sub-step, or a step without sub-steps.
struct Unit<'r> {
    step: usize,
    substep: Option<usize>,
    text: &'r str,
}

impl<'v> SilverBuilder<'v> {
    /// Indexes the vocabulary, rejecting one that is inconsistent (`path` names it in errors).
    pub fn new(vocabulary: &'v ObjectVocabulary, path: &Path) -> Result<Self, DataError> {
        validate_vocabulary(vocabulary, path)?;
        let mut objects = PhraseIndex::default();
        for (i, concept) in vocabulary.objects.iter().enumerate() {
            objects.insert(&concept.name, i);
            for alias in &concept.aliases {
                objects.insert(alias, i);
            }
        }
        // Plurals only where no explicit form claimed the words.
        for (i, concept) in vocabulary.objects.iter().enumerate() {
            objects.insert_with_plurals(&concept.name, i);
            for alias in &concept.aliases {
                objects.insert_with_plurals(alias, i);
            }
        }
        let mut verbs = PhraseIndex::default();
        for (i, rule) in vocabulary.verbs.iter().enumerate() {
            for form in &rule.forms {
                verbs.insert(form, i);
            }
        }
        let by_name = vocabulary
            .objects
            .iter()
            .enumerate()
            .map(|(i, c)| (c.name.as_str(), i))
            .collect();
        Ok(SilverBuilder {
            vocabulary,
            objects,
            verbs,
            by_name,
        })
    }

    fn concept(&self, index: usize) -> &'v ObjectConcept {
        &self.vocabulary.objects[index]
    }

    fn category(&self, index: usize) -> ObjectCategory {
        self.concept(index)
            .category()
            .expect("validated: every class path starts with a category")
    }

    fn rule(&self, index: usize) -> &'v VerbRule {
        &self.vocabulary.verbs[index]
    }

    fn analyse(&self, text: &str) -> Analysis {
        let words = tokens(text);
        let mut pieces = Vec::new();
        let mut at = 0;
        while at < words.len() {
            // Step texts are imperatives: at the start of a clause a word that is both a verb
            // and a noun ("grill", "whisk", "trash", "drink") is the verb.
            let previous = at.checked_sub(1).map(|i| words[i].as_str());
            let clause_start = matches!(previous, None | Some("and" | "then"));
            // After a determiner a verb form is a noun: "the slices of meat".
            let after_determiner = matches!(previous, Some("the" | "a" | "an" | "some" | "of"));
            // A participle right before an object is an adjective: "diced golden melon".
            let verb = self.verbs.longest_at(&words, at).filter(|(len, _)| {
                let participle = words[at + len - 1].ends_with("ed")
                    && self.objects.longest_at(&words, at + len).is_some();
                !after_determiner && !participle
            });
            let object = self.objects.longest_at(&words, at);
            if let (true, Some((len, rule))) = (clause_start, verb) {
                pieces.push(Piece::Verb(*rule));
                at += len;
            } else if let Some((len, concept)) = object {
                pieces.push(Piece::Object(*concept));
                at += len;
            } else if let Some((len, rule)) = verb {
                pieces.push(Piece::Verb(*rule));
                at += len;
            } else {
                pieces.push(match Preposition::parse(&words[at]) {
                    Some(p) => Piece::Preposition(p),
                    None if words[at] == "of" => Piece::Of,
                    None => Piece::Word,
                });
                at += 1;
            }
        }
        Analysis { pieces }
    }

    /// The canonical names of the objects a text mentions, in order (no implied tools).
    pub fn mentions(&self, text: &str) -> Vec<&'v str> {
        self.analyse(text)
            .objects()
            .into_iter()
            .map(|c| self.concept(c).name.as_str())
            .collect()
    }

    /// The class path one level up: `tool/cookware` for `tool/cookware/wok`.
    fn kind_of(&self, concept: usize) -> &'v str {
        let path = &self.concept(concept).class_path;
        path.rsplit_once('/')
            .map_or(path.as_str(), |(parent, _)| parent)
    }

    /// The first two class-path segments: `appliance/heat` for `appliance/heat/oven/microwave`.
    fn family_of(&self, concept: usize) -> &'v str {
        let path = self.concept(concept).class_path.as_str();
        path.match_indices('/')
            .nth(1)
            .map_or(path, |(end, _)| &path[..end])
    }

    /// The objects a verb implies for a text, resolved against what the video mentions.
    fn implied(&self, rule: &VerbRule, mentioned: &[usize], video_objects: &[usize]) -> Vec<usize> {
        let implied: Vec<usize> = rule
            .implies
            .iter()
            .map(|name| self.by_name[name.as_str()])
            .collect();
        let mut out = Vec::new();
        for &wanted in &implied {
            if mentioned.contains(&wanted) {
                continue;
            }
            let kind = self.kind_of(wanted);
            let family = self.family_of(wanted);
            let same_kind = |c: &usize| self.kind_of(*c) == kind && !implied.contains(c);
            let same_family = |c: &usize| self.family_of(*c) == family && !implied.contains(c);
            if mentioned.iter().any(same_family) {
                // The text names its own tool of this family ("fry in the wok", "heat water
                // in the microwave").
                continue;
            }
            let chosen = if video_objects.contains(&wanted) {
                wanted
            } else {
                video_objects
                    .iter()
                    .copied()
                    .find(same_kind)
                    .unwrap_or(wanted)
            };
            out.push(chosen);
        }
        out
    }

    /// The silver annotation of one record.
    pub fn annotate(&self, record: &GoalStepRecord) -> SpatialAnnotation {
        // Texts in time order: each step's own description, then its sub-steps.
        let mut texts: Vec<&str> = Vec::new();
        let mut units: Vec<Unit> = Vec::new();
        for (s, step) in record.steps.iter().enumerate() {
            texts.push(&step.description);
            if step.substeps.is_empty() {
                units.push(Unit {
                    step: s,
                    substep: None,
                    text: &step.description,
                });
            }
            for (u, sub) in step.substeps.iter().enumerate() {
                texts.push(&sub.description);
                units.push(Unit {
                    step: s,
                    substep: Some(u),
                    text: &sub.description,
                });
            }
        }
        let analyses: Vec<Analysis> = texts.iter().map(|t| self.analyse(t)).collect();

        // 1. Mentioned objects in order of first mention, with what their first mention says.
        let mut order: Vec<usize> = Vec::new();
        let mut created_first = BTreeSet::new();
        let mut hints: BTreeMap<usize, PlaceHint> = BTreeMap::new();
        for analysis in &analyses {
            let creates = analysis.verbs().iter().any(|v| self.rule(*v).creates);
            for c in analysis.objects() {
                if !order.contains(&c) {
                    order.push(c);
                    if creates {
                        created_first.insert(c);
                    }
                    // "from" attaches to the verb's object: in "scoop rice into a bowl from
                    // the rice cooker" the rice, not the bowl, comes from the cooker.
                    if let Some((_, _, carrier)) = analysis.direction(&[Preposition::From]) {
                        if analysis.direct_objects().contains(&c) && self.can_carry(carrier) {
                            hints.entry(c).or_insert(PlaceHint {
                                relation: self.relation_for(Preposition::To, carrier),
                                carrier,
                            });
                        }
                    }
                }
            }
            for (container, content) in analysis.of_pairs() {
                if self.category(container) == ObjectCategory::Container
                    && matches!(self.category(content), ObjectCategory::Ingredient)
                {
                    hints.entry(content).or_insert(PlaceHint {
                        relation: Relation::Holds,
                        carrier: container,
                    });
                }
            }
        }

        // 2. Implied tools, per unit.
        let mentioned_in_video = order.clone();
        let unit_analyses: Vec<Analysis> = units.iter().map(|u| self.analyse(u.text)).collect();
        let unit_implied: Vec<Vec<usize>> = unit_analyses
            .iter()
            .map(|a| {
                let mentioned = a.objects();
                let mut implied = Vec::new();
                for v in a.verbs() {
                    for c in self.implied(self.rule(v), &mentioned, &mentioned_in_video) {
                        if !implied.contains(&c) && !mentioned.contains(&c) {
                            implied.push(c);
                        }
                    }
                }
                implied
            })
            .collect();
        for c in unit_implied.iter().flatten() {
            if !order.contains(c) {
                order.push(*c);
            }
        }

        // 3. Nodes and initial placements.
        let mut states: BTreeMap<usize, String> = BTreeMap::new();
        for &c in &order {
            states.insert(c, self.initial_state(c, created_first.contains(&c)));
        }
        let mut parent: BTreeMap<usize, PlaceHint> = BTreeMap::new();
        let mut queue = order.clone();
        let mut i = 0;
        while i < queue.len() {
            let c = queue[i];
            i += 1;
            if states[&c] == "to_be_made" {
                continue;
            }
            let hint = hints.get(&c).copied().or_else(|| {
                self.vocabulary
                    .place_of(self.concept(c))
                    .map(|place| PlaceHint {
                        relation: place.relation,
                        carrier: self.by_name[place.carrier.as_str()],
                    })
            });
            let Some(hint) = hint else { continue };
            if hint.carrier == c || creates_cycle(&parent, c, hint.carrier) {
                continue;
            }
            parent.insert(c, hint);
            if let std::collections::btree_map::Entry::Vacant(slot) = states.entry(hint.carrier) {
                slot.insert(self.initial_state(hint.carrier, false));
                queue.push(hint.carrier);
            }
        }
        let order = queue;
        let id = |c: usize| slug(&self.concept(c).name);

        // 4. Changes, unit by unit.
        let mut changes = Vec::with_capacity(units.len());
        for ((unit, analysis), implied) in units.iter().zip(&unit_analyses).zip(&unit_implied) {
            let mentioned = analysis.objects();
            let mut participants: Vec<usize> = mentioned.clone();
            participants.extend(implied.iter().copied().filter(|c| !mentioned.contains(c)));
            let mut next: BTreeMap<usize, String> = BTreeMap::new();
            let mut placements = Vec::new();
            let acted_on = analysis.direct_objects();
            for v in analysis.verbs() {
                let rule = self.rule(v);
                if let Some(result) = rule.result_state.as_deref().filter(|s| !s.is_empty()) {
                    let cleans = CLEAN_STATES.contains(&result);
                    for &c in &participants {
                        match self.category(c) {
                            ObjectCategory::Ingredient | ObjectCategory::Product
                                if acted_on.contains(&c) =>
                            {
                                next.insert(c, result.to_string());
                            }
                            // Washing leaves the tools it names clean; any other use leaves
                            // every tool taking part used.
                            ObjectCategory::Tool | ObjectCategory::Container => {
                                if !cleans {
                                    next.insert(c, "used".to_string());
                                } else if mentioned.contains(&c) {
                                    next.insert(c, "clean".to_string());
                                }
                            }
                            _ => {}
                        }
                    }
                }
                if let Some(state) = rule.appliance_state.as_deref() {
                    // A pure switch verb ("turn on") works any appliance; a cooking verb
                    // ("fry") only the heat source it uses.
                    let switch_only = rule.result_state.as_deref().is_none_or(str::is_empty);
                    for &c in &participants {
                        if self.category(c) == ObjectCategory::Appliance
                            && (switch_only
                                || class_covers("appliance/heat", &self.concept(c).class_path))
                        {
                            next.insert(c, state.to_string());
                        }
                    }
                }
                if rule.moves {
                    placements.extend(self.moves(analysis, rule, &mentioned, implied));
                }
            }
            for &c in &participants {
                if states[&c] == "to_be_made" && !next.contains_key(&c) {
                    next.insert(c, "made".to_string());
                }
            }
            let mut state_changes = Vec::new();
            for (c, to) in next {
                let from = states
                    .insert(c, to.clone())
                    .expect("every participant is a node");
                if from != to {
                    state_changes.push(StateChange {
                        object: id(c),
                        from,
                        to,
                    });
                }
            }
            placements.dedup();
            changes.push(GraphChange {
                step: unit.step,
                substep: unit.substep,
                description: unit.text.trim().to_string(),
                participants: participants.iter().map(|c| id(*c)).collect(),
                state_changes,
                placements: placements
                    .into_iter()
                    .map(|(placed, relation, carrier)| Edge {
                        from: id(placed),
                        relation,
                        to: id(carrier),
                    })
                    .collect(),
            });
        }

        // 5. The initial graph, with final states from the last change.
        let mut initial_states: BTreeMap<usize, String> = BTreeMap::new();
        for &c in &order {
            initial_states.insert(c, self.initial_state(c, created_first.contains(&c)));
        }
        let nodes = order
            .iter()
            .map(|&c| ObjectNode {
                id: id(c),
                name: self.concept(c).name.clone(),
                category: self.category(c),
                initial_state: initial_states[&c].clone(),
                final_state: Some(states[&c].clone()),
            })
            .collect();
        let edges = order
            .iter()
            .filter_map(|c| parent.get(c).map(|hint| (*c, *hint)))
            .map(|(c, hint)| match hint.relation {
                Relation::Holds => Edge {
                    from: id(hint.carrier),
                    relation: Relation::Holds,
                    to: id(c),
                },
                relation => Edge {
                    from: id(c),
                    relation,
                    to: id(hint.carrier),
                },
            })
            .collect();
        let action_objects = record
            .actions()
            .iter()
            .map(|a| {
                self.analyse(&a.text)
                    .objects()
                    .into_iter()
                    .map(id)
                    .collect()
            })
            .collect();
        SpatialAnnotation {
            video_id: record.video_id.clone(),
            tier: Tier::Silver,
            initial: SceneGraph { nodes, edges },
            action_objects,
            changes,
            notes: None,
        }
    }

    /// Objects that can hold or carry others: furniture, appliances, containers, cookware.
    fn can_carry(&self, c: usize) -> bool {
        match self.category(c) {
            ObjectCategory::Furniture | ObjectCategory::Appliance | ObjectCategory::Container => {
                true
            }
            ObjectCategory::Tool => class_covers("tool/cookware", &self.concept(c).class_path),
            _ => false,
        }
    }

    fn initial_state(&self, c: usize, created_first: bool) -> String {
        let concept = self.concept(c);
        let is_dish = class_covers("product/dish", &concept.class_path);
        if self.category(c) == ObjectCategory::Product && (created_first || is_dish) {
            return "to_be_made".to_string();
        }
        self.vocabulary.initial_state_of(concept).to_string()
    }

    fn relation_for(&self, preposition: Preposition, carrier: usize) -> Relation {
        match preposition {
            Preposition::Onto => Relation::On,
            Preposition::Into => Relation::In,
            _ if SURFACES
                .iter()
                .any(|s| class_covers(s, &self.concept(carrier).class_path)) =>
            {
                Relation::On
            }
            _ => Relation::In,
        }
    }

    /// New placements of a moving verb: (placed, relation, carrier).
    fn moves(
        &self,
        analysis: &Analysis,
        rule: &VerbRule,
        mentioned: &[usize],
        implied: &[usize],
    ) -> Vec<(usize, Relation, usize)> {
        let movable = |c: &usize| {
            !matches!(
                self.category(*c),
                ObjectCategory::Furniture | ObjectCategory::Appliance
            )
        };
        let wanted = [Preposition::Into, Preposition::Onto, Preposition::To];
        if let Some((moved, preposition, carrier)) = analysis.direction(&wanted) {
            if self.can_carry(carrier) {
                let relation = self.relation_for(preposition, carrier);
                return moved
                    .into_iter()
                    .filter(movable)
                    .map(|m| (m, relation, carrier))
                    .collect();
            }
        }
        // An implied destination: the plate for serving, the bin for throwing away.
        let destination = rule
            .implies
            .iter()
            .map(|name| self.by_name[name.as_str()])
            .find_map(|want| {
                implied
                    .iter()
                    .chain(mentioned)
                    .copied()
                    .find(|c| *c == want || self.kind_of(*c) == self.kind_of(want))
            });
        let Some(carrier) = destination.filter(|c| self.can_carry(*c)) else {
            return vec![];
        };
        let relation = self.relation_for(Preposition::To, carrier);
        mentioned
            .iter()
            .copied()
            .filter(|c| *c != carrier && movable(c))
            .map(|m| (m, relation, carrier))
            .collect()
    }
}

/// True when placing `child` on `carrier` would close a loop of placements.
fn creates_cycle(parent: &BTreeMap<usize, PlaceHint>, child: usize, carrier: usize) -> bool {
    let mut current = carrier;
    let mut steps = 0;
    while let Some(hint) = parent.get(&current) {
        if hint.carrier == child || steps > parent.len() {
            return true;
        }
        current = hint.carrier;
        steps += 1;
    }
    false
}

/// Checks the vocabulary's internal references: categories, class paths, places, verb rules.
pub fn validate_vocabulary(vocabulary: &ObjectVocabulary, path: &Path) -> Result<(), DataError> {
    let mut errors = Vec::new();
    let mut names = BTreeMap::new();
    let mut forms: BTreeMap<Vec<String>, usize> = BTreeMap::new();
    for (i, concept) in vocabulary.objects.iter().enumerate() {
        let at = format!("/objects/{i}");
        if let Some(first) = names.insert(concept.name.as_str(), i) {
            errors.push(DataError::semantic(
                path,
                format!("{at}/name"),
                format!(
                    "duplicate name `{}` (first at /objects/{first})",
                    concept.name
                ),
            ));
        }
        let category = concept.class_path.split('/').next().unwrap_or("");
        if ObjectCategory::parse(category).is_none() {
            errors.push(DataError::semantic(
                path,
                format!("{at}/class_path"),
                format!(
                    "unknown category `{category}`: a class path starts with one of {}",
                    ObjectCategory::ALL.map(|c| c.as_str()).join(", ")
                ),
            ));
        }
        let last = concept.class_path.rsplit('/').next().unwrap_or("");
        if last != slug(&concept.name) {
            errors.push(DataError::semantic(
                path,
                format!("{at}/class_path"),
                format!(
                    "class path `{}` must end in `{}` (the name in snake_case)",
                    concept.class_path,
                    slug(&concept.name)
                ),
            ));
        }
        for form in std::iter::once(&concept.name).chain(&concept.aliases) {
            if let Some(first) = forms.insert(tokens(form), i) {
                if first != i {
                    errors.push(DataError::semantic(
                        path,
                        format!("{at}/aliases"),
                        format!(
                            "surface form `{form}` also names /objects/{first} (`{}`)",
                            vocabulary.objects[first].name
                        ),
                    ));
                }
            }
        }
    }
    let carrier_ok = |name: &str| {
        vocabulary.concept(name).is_some_and(|c| {
            matches!(
                c.category(),
                Some(ObjectCategory::Furniture | ObjectCategory::Appliance)
            )
        })
    };
    for (i, concept) in vocabulary.objects.iter().enumerate() {
        if let Some(place) = &concept.place {
            if !carrier_ok(&place.carrier) || place.relation == Relation::Holds {
                errors.push(DataError::semantic(
                    path,
                    format!("/objects/{i}/place"),
                    format!(
                        "place `{} {}` must be `in`/`on` a furniture or appliance concept",
                        place.relation.as_str(),
                        place.carrier
                    ),
                ));
            }
        }
    }
    for (i, rule) in vocabulary.placement.iter().enumerate() {
        if !carrier_ok(&rule.place.carrier) || rule.place.relation == Relation::Holds {
            errors.push(DataError::semantic(
                path,
                format!("/placement/{i}/place"),
                format!(
                    "place `{}` must be a furniture or appliance concept",
                    rule.place.carrier
                ),
            ));
        }
    }
    for (i, rule) in vocabulary.verbs.iter().enumerate() {
        for (j, name) in rule.implies.iter().enumerate() {
            if vocabulary.concept(name).is_none() {
                errors.push(DataError::semantic(
                    path,
                    format!("/verbs/{i}/implies/{j}"),
                    format!("`{name}` is not an object concept of the vocabulary"),
                ));
            }
        }
    }
    match errors.len() {
        0 => Ok(()),
        _ => Err(DataError::Invalid { errors }),
    }
}
