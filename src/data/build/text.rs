//! Finding known phrases in step texts: a tokenizer and a longest-match phrase index.
//!
//! Ego4D step texts are short imperative or third-person phrases ("Slice the onions", "adds
//! salt to the pan"). Matching lower-cased word sequences against the vocabulary's surface
//! forms, longest first, is enough to find the objects and verbs they mention; the gold tier
//! corrects what it gets wrong.

use std::collections::HashMap;

/// Lower-case ASCII alphanumeric runs of `text` ("Stir-fry the pan's" → stir, fry, the, pan, s).
pub fn tokens(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|t| !t.is_empty())
        .map(str::to_ascii_lowercase)
        .collect()
}

/// Word sequences mapped to values; lookups find the longest sequence starting at a position.
#[derive(Debug, Clone)]
pub struct PhraseIndex<T> {
    /// Phrases by first token, longest first.
    by_first: HashMap<String, Vec<(Vec<String>, T)>>,
}

impl<T: Clone> Default for PhraseIndex<T> {
    fn default() -> Self {
        PhraseIndex {
            by_first: HashMap::new(),
        }
    }
}

impl<T: Clone> PhraseIndex<T> {
    /// Adds `phrase` unless an identical word sequence is already there; returns whether it was
    /// added. First come wins, so explicit forms should be inserted before derived ones.
    pub fn insert(&mut self, phrase: &str, value: T) -> bool {
        let words = tokens(phrase);
        let Some(first) = words.first().cloned() else {
            return false;
        };
        let bucket = self.by_first.entry(first).or_default();
        if bucket.iter().any(|(w, _)| *w == words) {
            return false;
        }
        bucket.push((words, value));
        bucket.sort_by_key(|(w, _)| std::cmp::Reverse(w.len()));
        true
    }

    /// Adds `phrase` and its plural forms (last word + s / es / y→ies) where they are free.
    pub fn insert_with_plurals(&mut self, phrase: &str, value: T) {
        self.insert(phrase, value.clone());
        for plural in plurals(phrase) {
            self.insert(&plural, value.clone());
        }
    }

    /// True when this exact word sequence is indexed.
    pub fn contains(&self, phrase: &str) -> bool {
        let words = tokens(phrase);
        words.first().is_some_and(|first| {
            self.by_first
                .get(first)
                .is_some_and(|b| b.iter().any(|(w, _)| *w == words))
        })
    }

    /// The longest phrase that starts at `tokens[at]`: its length in tokens and its value.
    pub fn longest_at(&self, tokens: &[String], at: usize) -> Option<(usize, &T)> {
        let bucket = self.by_first.get(tokens.get(at)?)?;
        bucket
            .iter()
            .find(|(words, _)| tokens[at..].starts_with(words))
            .map(|(words, value)| (words.len(), value))
    }
}

/// Regular English plurals of a phrase's last word.
fn plurals(phrase: &str) -> Vec<String> {
    let phrase = phrase.trim();
    if phrase.ends_with('s') {
        return vec![];
    }
    let mut out = vec![format!("{phrase}s")];
    if phrase.ends_with("sh")
        || phrase.ends_with("ch")
        || phrase.ends_with('x')
        || phrase.ends_with('o')
    {
        out.push(format!("{phrase}es"));
    }
    if let Some(stem) = phrase.strip_suffix('y') {
        if !stem.ends_with(['a', 'e', 'i', 'o', 'u']) {
            out.push(format!("{stem}ies"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn longest_phrase_wins() {
        let mut index = PhraseIndex::default();
        index.insert("pan", 1);
        index.insert("frying pan", 2);
        index.insert_with_plurals("tomato", 3);
        let t = tokens("Put the Frying-pan on; add tomatoes");
        assert_eq!(index.longest_at(&t, 2), Some((2, &2)));
        assert_eq!(index.longest_at(&t, 3), Some((1, &1)));
        assert_eq!(index.longest_at(&t, 6), Some((1, &3)));
        assert_eq!(index.longest_at(&t, 0), None);
    }

    #[test]
    fn first_insert_wins() {
        let mut index = PhraseIndex::default();
        assert!(index.insert("peas", 1));
        index.insert_with_plurals("pea", 2);
        assert_eq!(index.longest_at(&tokens("peas"), 0), Some((1, &1)));
    }
}
