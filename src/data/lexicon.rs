//! The object lexicon: every object name that occurs in the spatial data, with its category and
//! a short class path, compiled by `retask data build` from the scene graphs and the object
//! vocabulary. The augmentation samples its extra ingredients, tools and furniture from here.
//!
//! A class path is `category/class/.../name`, e.g. `ingredient/protein/fish/salmon` or
//! `tool/cutting/knife`. Its first segment is always the object's [`ObjectCategory`] and its
//! last segment the object's own name in snake_case, so a class path identifies an object kind
//! and every prefix of it names a class of kinds.

use crate::data::scene::ObjectCategory;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One object kind of the lexicon.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LexiconEntry {
    /// Canonical name, as used in [`crate::data::scene::ObjectNode::name`].
    pub name: String,
    pub category: ObjectCategory,
    /// `category/class/.../name_in_snake_case`.
    pub class_path: String,
    /// BEHAVIOR-1K synset this kind maps to, when one fits (e.g. `frying_pan.n.01`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synset: Option<String>,
    /// BEHAVIOR-1K properties of that synset that are set (e.g. `cookable`, `sliceable`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub properties: Vec<String>,
    /// Number of videos whose initial scene graph contains this kind.
    pub videos: usize,
}

/// The lexicon, entries sorted by category (in [`ObjectCategory::ALL`] order), then name.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Lexicon {
    pub entries: Vec<LexiconEntry>,
}

impl Lexicon {
    /// The entry with this canonical name.
    pub fn get(&self, name: &str) -> Option<&LexiconEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The class path of a name, if the name is in the lexicon.
    pub fn class_path(&self, name: &str) -> Option<&str> {
        self.get(name).map(|e| e.class_path.as_str())
    }

    /// The entries of one category, in lexicon order.
    pub fn of_category(&self, category: ObjectCategory) -> impl Iterator<Item = &LexiconEntry> {
        self.entries.iter().filter(move |e| e.category == category)
    }

    pub fn ingredients(&self) -> impl Iterator<Item = &LexiconEntry> {
        self.of_category(ObjectCategory::Ingredient)
    }

    pub fn tools(&self) -> impl Iterator<Item = &LexiconEntry> {
        self.of_category(ObjectCategory::Tool)
    }

    pub fn furniture(&self) -> impl Iterator<Item = &LexiconEntry> {
        self.of_category(ObjectCategory::Furniture)
    }
}

/// True when `class_path` is `class` itself or lies below it (`tool/cutting` covers
/// `tool/cutting/knife` but not `tool/cuttingboard`).
pub fn class_covers(class: &str, class_path: &str) -> bool {
    let class = class.trim_end_matches('/');
    class_path == class
        || (class_path.starts_with(class) && class_path.as_bytes().get(class.len()) == Some(&b'/'))
}

/// The snake_case form of a name, used as the last class-path segment and as node ids.
pub fn slug(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    for c in name.trim().chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('_') && !out.is_empty() {
            out.push('_');
        }
    }
    while out.ends_with('_') {
        out.pop();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_prefixes_respect_segment_boundaries() {
        assert!(class_covers("tool/cutting", "tool/cutting/knife"));
        assert!(class_covers("tool/cutting/", "tool/cutting/knife"));
        assert!(class_covers("tool/cutting/knife", "tool/cutting/knife"));
        assert!(!class_covers("tool/cutting", "tool/cuttingboard"));
        assert!(!class_covers("tool/cutting/knife", "tool/cutting"));
    }

    #[test]
    fn slugs_are_snake_case() {
        assert_eq!(slug("Frying pan"), "frying_pan");
        assert_eq!(slug(" soy-sauce (dark) "), "soy_sauce_dark");
    }
}
