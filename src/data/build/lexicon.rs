//! Compiling the lexicon from the spatial data: every object name that occurs in a video's
//! initial graph (gold where there is one, else silver), with its class path from the
//! vocabulary and the BEHAVIOR-1K properties of its synset.

use crate::data::lexicon::{Lexicon, LexiconEntry};
use crate::data::scene::{ObjectCategory, SpatialAnnotation};
use crate::data::vocabulary::ObjectVocabulary;
use crate::data::DataError;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// BEHAVIOR-1K synsets and the boolean properties set on each.
#[derive(Debug, Clone, Default)]
pub struct Synsets {
    properties: BTreeMap<String, Vec<String>>,
}

impl Synsets {
    /// Reads `synsets.csv`: a header `synset,hypernyms,prune,is_custom,<properties...>,objectType`.
    pub fn read(path: &Path) -> Result<Synsets, DataError> {
        let text = crate::data::io::read_text(path)?;
        let mut lines = text.lines();
        let header = split_csv_line(lines.next().unwrap_or_default());
        let first_property = header.iter().position(|h| h == "is_custom").map(|i| i + 1);
        let last_property = header.iter().position(|h| h == "objectType");
        let (Some(from), Some(to)) = (first_property, last_property) else {
            return Err(DataError::Source {
                path: path.to_path_buf(),
                problem:
                    "header lacks `is_custom` or `objectType`; is this BEHAVIOR-1K synsets.csv?"
                        .into(),
            });
        };
        let mut properties = BTreeMap::new();
        for line in lines.filter(|l| !l.trim().is_empty()) {
            let fields = split_csv_line(line);
            let set = (from..to.min(fields.len()))
                .filter(|&i| fields[i] == "1")
                .map(|i| header[i].clone())
                .collect();
            properties.insert(fields[0].clone(), set);
        }
        Ok(Synsets { properties })
    }

    pub fn contains(&self, synset: &str) -> bool {
        self.properties.contains_key(synset)
    }

    /// The set properties of a synset (empty when unknown).
    pub fn properties(&self, synset: &str) -> &[String] {
        self.properties.get(synset).map_or(&[], Vec::as_slice)
    }
}

/// Splits one CSV line, honouring double quotes.
fn split_csv_line(line: &str) -> Vec<String> {
    let mut fields = vec![String::new()];
    let mut quoted = false;
    for c in line.chars() {
        match c {
            '"' => quoted = !quoted,
            ',' if !quoted => fields.push(String::new()),
            c => fields.last_mut().expect("starts with one field").push(c),
        }
    }
    fields
}

/// The lexicon of the given annotations (one per video).
pub fn compile_lexicon<'a>(
    annotations: impl IntoIterator<Item = &'a SpatialAnnotation>,
    vocabulary: &ObjectVocabulary,
    synsets: &Synsets,
) -> Result<Lexicon, DataError> {
    let mut videos: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for annotation in annotations {
        for node in &annotation.initial.nodes {
            videos
                .entry(node.name.as_str())
                .or_default()
                .insert(annotation.video_id.as_str());
        }
    }
    let mut entries = Vec::with_capacity(videos.len());
    for (name, in_videos) in videos {
        let concept = vocabulary.concept(name).ok_or_else(|| DataError::Source {
            path: "knowledge/vocabulary.json".into(),
            problem: format!(
                "object `{name}` occurs in a scene graph but is not a vocabulary concept; add it"
            ),
        })?;
        let category = concept.category().unwrap_or(ObjectCategory::Other);
        let properties = concept
            .synset
            .as_deref()
            .map(|s| synsets.properties(s).to_vec())
            .unwrap_or_default();
        entries.push(LexiconEntry {
            name: name.to_string(),
            category,
            class_path: concept.class_path.clone(),
            synset: concept.synset.clone(),
            properties,
            videos: in_videos.len(),
        });
    }
    entries.sort_by(|a, b| a.category.cmp(&b.category).then(a.name.cmp(&b.name)));
    Ok(Lexicon { entries })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_quotes_protect_commas() {
        assert_eq!(
            split_csv_line(r#"acid.n.01,"a.n.01,b.n.01",0,1"#),
            ["acid.n.01", "a.n.01,b.n.01", "0", "1"]
        );
    }
}
