//! Φc: the core activity C = [v, n], one verb–noun pair for the person's main goal.
//!
//! The paper asks the model to use "only words available from the input initial scene graph
//! G" for the noun; here that is a run-time enum over [`name_words`] of G (whole object names
//! and their words), so the noun cannot be anything else. The verb is one lower-case word.

use crate::engine::json::{restrict_enum, schema_of};
use crate::transfer::render::name_words;
use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The core activity C.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CoreActivity {
    /// What the person does, one verb in lower case ("cook").
    pub verb: String,
    /// What they do it to or make: a word of the source scene's object names ("steak").
    pub noun: String,
}

impl std::fmt::Display for CoreActivity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.verb, self.noun)
    }
}

/// The longest verb (in letters) the schema allows.
const MAX_VERB_LEN: usize = 16;

/// The words the noun may be: the [`name_words`] of G that S mentions (each word of a name
/// appears in S, as it is or with a plural ending: `potato` for "Peel potatoes"), since the
/// core activity is what S is about; all of G's name words when S mentions none of them; the
/// words of S of three letters or more for a source scene without objects. Lower case,
/// first-seen order.
pub fn noun_candidates(source: &Scene, sequence: &[String]) -> Vec<String> {
    let said = words_of(sequence);
    let words = name_words(source);
    let mentioned: Vec<String> = words
        .iter()
        .filter(|name| {
            name.split_whitespace()
                .all(|w| said.iter().any(|s| is_form_of(s, w)))
        })
        .cloned()
        .collect();
    if !mentioned.is_empty() {
        return mentioned;
    }
    if !words.is_empty() {
        return words;
    }
    said.into_iter()
        .filter(|w| w.chars().filter(|c| c.is_alphabetic()).count() >= 3)
        .collect()
}

/// The distinct lower-case words of S, in order.
fn words_of(sequence: &[String]) -> Vec<String> {
    let mut words: Vec<String> = Vec::new();
    for step in sequence {
        for word in step.to_lowercase().split(|c: char| !c.is_alphanumeric()) {
            if !word.is_empty() && !words.iter().any(|w| w == word) {
                words.push(word.to_owned());
            }
        }
    }
    words
}

/// True when `said` is `word` or an English plural of it (`potatoes`, `berries`, `knives`).
fn is_form_of(said: &str, word: &str) -> bool {
    said == word
        || said.strip_suffix('s') == Some(word)
        || said.strip_suffix("es") == Some(word)
        || (word.ends_with('y') && said.strip_suffix("ies") == word.strip_suffix('y'))
        || (word.ends_with("fe") && said.strip_suffix("ves") == word.strip_suffix("fe"))
        || (word.ends_with('f') && said.strip_suffix("ves") == word.strip_suffix('f'))
}

/// Φc's schema: [`CoreActivity`] with the verb one lower-case word and the noun one of
/// `nouns` ([`noun_candidates`]); `None` when there is no candidate.
pub fn schema(nouns: &[String]) -> Option<Value> {
    let mut schema = schema_of::<CoreActivity>();
    let verb = super::node(&mut schema, "/properties/verb");
    verb["pattern"] = Value::String(format!("^[a-z]{{2,{MAX_VERB_LEN}}}$"));
    restrict_enum(&mut schema, "/properties/noun", nouns.iter().cloned()).ok()?;
    Some(schema)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::scene::SceneNode;

    #[test]
    fn the_noun_is_narrowed_to_words_of_g() {
        let scene = Scene {
            nodes: vec![SceneNode {
                id: "p".into(),
                name: "frying pan".into(),
                category: None,
                initial_state: None,
                final_state: None,
            }],
            edges: vec![],
        };
        // S mentions none of the names: every word of G.
        let nouns = noun_candidates(&scene, &[]);
        let schema = schema(&nouns).unwrap();
        crate::engine::json::check_supported(&schema).unwrap();
        assert_eq!(
            schema["properties"]["noun"]["enum"],
            serde_json::json!(["frying pan", "frying", "pan"])
        );
        assert!(schema["properties"]["verb"]["pattern"].is_string());
        let mentioned = noun_candidates(&scene, &["Heat the pans".into()]);
        assert_eq!(mentioned, ["pan"]);
        let from_s = noun_candidates(&Scene::default(), &["Fry an egg, then eat it".into()]);
        assert_eq!(from_s, ["fry", "egg", "then", "eat"]);
        assert!(super::schema(&[]).is_none());
    }
}
