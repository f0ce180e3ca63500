//! Words for judging: lower-case word lists, a small English lemmatiser (plural nouns,
//! `-ing` / `-ed` / `-s` verbs) and whole-word mentions of object names in step texts.

/// The lower-case alphanumeric words of `text`, in order.
pub fn words(text: &str) -> Vec<String> {
    text.to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_owned)
        .collect()
}

/// The singular of an English noun, for comparison: `potatoes` → `potato`, `berries` →
/// `berry`, `knives` → `knife`, `dishes` → `dish`, `eggs` → `egg`; words of three letters or
/// fewer and words in `ss` are left alone.
pub fn noun_lemma(word: &str) -> String {
    let w = word.to_lowercase();
    if w.len() <= 3 || w.ends_with("ss") {
        return w;
    }
    if let Some(stem) = w.strip_suffix("ies") {
        return format!("{stem}y");
    }
    if let Some(stem) = w.strip_suffix("ives") {
        return format!("{stem}ife");
    }
    if let Some(stem) = w.strip_suffix("oes") {
        return format!("{stem}o");
    }
    for ending in ["shes", "ches", "xes", "sses", "zes"] {
        if let Some(stem) = w.strip_suffix(ending) {
            return format!("{stem}{}", &ending[..ending.len() - 2]);
        }
    }
    if let Some(stem) = w.strip_suffix('s') {
        if !stem.ends_with('u') && !stem.ends_with('i') {
            return stem.to_owned();
        }
    }
    w
}

/// The base form of an English verb, for comparison: `frying` / `fried` / `fries` → `fry`,
/// `cooking` / `cooked` / `cooks` → `cook`, `making` → `make`, `chopped` → `chop`. Crude (an
/// `-e` is restored after a single consonant that follows a vowel pair it cannot see), but
/// the same on both sides of a comparison, which is all it is used for.
pub fn verb_lemma(word: &str) -> String {
    let w = word.to_lowercase();
    // A doubled final consonant (`chopp`, `stirr`) is undone, and then no `e` was lost.
    let base = |stem: &str| -> String {
        let b = stem.as_bytes();
        let n = b.len();
        if n >= 2 && b[n - 1] == b[n - 2] && !b"aeioulsz".contains(&b[n - 1]) {
            stem[..n - 1].to_owned()
        } else {
            restore_e(stem)
        }
    };
    if w.len() > 5 {
        if let Some(stem) = w.strip_suffix("ing") {
            return base(stem);
        }
    }
    if w.len() > 4 {
        if let Some(stem) = w.strip_suffix("ied") {
            return format!("{stem}y");
        }
        if let Some(stem) = w.strip_suffix("ed") {
            return base(stem);
        }
        if let Some(stem) = w.strip_suffix("ies") {
            return format!("{stem}y");
        }
    }
    noun_lemma(&w)
}

/// `mak` → `make`, `bak` → `bake`, `slic` → `slice`: a stem that lost its final `e`.
fn restore_e(stem: &str) -> String {
    let b = stem.as_bytes();
    let vowel = |c: u8| b"aeiou".contains(&c);
    let n = b.len();
    let lost_e = n >= 3
        && !vowel(b[n - 1])
        && vowel(b[n - 2])
        && !vowel(b[n - 3])
        && !b"wxy".contains(&b[n - 1])
        || stem.ends_with("ic")
        || stem.ends_with("uc")
        || stem.ends_with("rg")
        || stem.ends_with("dg")
        || stem.ends_with("as")
        || stem.ends_with("ov");
    let keeps = ["en", "er", "ol", "on", "om"];
    if lost_e && !keeps.iter().any(|k| stem.ends_with(k)) {
        format!("{stem}e")
    } else {
        stem.to_owned()
    }
}

/// The names of `names` that `text` mentions as whole words (the last word of a name may be
/// in the plural), longest names first and without overlaps: with `frying pan` and `pan`
/// both known, "heat the frying pan" mentions only `frying pan`. Returned longest first, then
/// in the order of `names`, without repeats. To search many texts for the same names, build
/// a [`NameIndex`] once.
pub fn mentions<'a>(text: &str, names: &[&'a str]) -> Vec<&'a str> {
    NameIndex::new(names.iter().copied()).mentions(text)
}

/// Names with the words [`mentions`] compares them by (noun lemmas), longest first: the
/// lemmas are computed once, not once per text searched (a judge reads every step of a
/// record against some 1,300 names and surface forms).
pub struct NameIndex<'a> {
    entries: Vec<(&'a str, Vec<String>)>,
}

impl<'a> NameIndex<'a> {
    pub fn new(names: impl IntoIterator<Item = &'a str>) -> NameIndex<'a> {
        let mut entries: Vec<(&'a str, Vec<String>)> = names
            .into_iter()
            .map(|n| {
                (
                    n,
                    words(n).iter().map(|w| noun_lemma(w)).collect::<Vec<_>>(),
                )
            })
            .filter(|(_, w)| !w.is_empty())
            .collect();
        entries.sort_by_key(|(_, w)| std::cmp::Reverse(w.len()));
        NameIndex { entries }
    }

    /// [`mentions`] of `text` among these names.
    pub fn mentions(&self, text: &str) -> Vec<&'a str> {
        let raw = words(text);
        let said: Vec<String> = raw.iter().map(|w| noun_lemma(w)).collect();
        // A modal verb is no object: "you can use the bowl" names no can.
        let mut taken: Vec<bool> = (0..said.len()).map(|i| is_modal_can(&raw, i)).collect();
        let mut found: Vec<&'a str> = Vec::new();
        for (name, name_words) in &self.entries {
            let k = name_words.len();
            if k > said.len() {
                continue;
            }
            for start in 0..=said.len() - k {
                if taken[start..start + k].iter().any(|t| *t) {
                    continue;
                }
                if said[start..start + k] == name_words[..] {
                    taken[start..start + k].iter_mut().for_each(|t| *t = true);
                    if !found.contains(name) {
                        found.push(name);
                    }
                }
            }
        }
        found
    }
}

/// Words after which "can" is the container: "a can", "the empty can", "two cans". Not
/// "this", which goes either way ("this can of beans", "this can be done"): the next word
/// decides.
const BEFORE_THE_NOUN: [&str; 21] = [
    "a", "an", "the", "each", "every", "one", "two", "three", "some", "any", "no", "my", "your",
    "its", "their", "our", "his", "her", "empty", "open", "opened",
];

/// Words after which "can" is the verb whatever comes before it: no noun phrase goes on
/// "the can be" or "each can not".
const ONLY_AFTER_THE_VERB: [&str; 2] = ["be", "not"];

/// Words after which "can" is the verb: "you can", "which can", "that can".
const BEFORE_THE_VERB: [&str; 11] = [
    "i", "you", "we", "they", "he", "she", "it", "who", "which", "that", "what",
];

/// Words after the container "can": "a can of beans", "the trash can in the corner", a text
/// that ends with it. After the verb comes a verb or an adverb ("can be", "can use", "can't",
/// "can only").
const AFTER_THE_NOUN: [&str; 20] = [
    "of", "opener", "lid", "and", "or", "with", "in", "on", "into", "onto", "to", "from", "for",
    "at", "by", "under", "near", "beside", "then", "until",
];

/// True when word `i` of `words` is the verb "can" (modal), not the container. The words of
/// step texts written by a model: "which can be used", "you can add", "the bowl can be
/// washed" (the verb) against "open the can", "a can of beans", "put the peel in the trash
/// can" (the object). The plural is always the object.
fn is_modal_can(words: &[String], i: usize) -> bool {
    if words[i] != "can" {
        return false;
    }
    let before = i.checked_sub(1).map(|j| words[j].as_str());
    let after = words.get(i + 1).map(String::as_str);
    if after.is_some_and(|w| ONLY_AFTER_THE_VERB.contains(&w)) {
        return true;
    }
    if before.is_some_and(|w| BEFORE_THE_NOUN.contains(&w) || w.chars().all(|c| c.is_ascii_digit()))
    {
        return false;
    }
    if before.is_some_and(|w| BEFORE_THE_VERB.contains(&w)) {
        return true;
    }
    !after.is_none_or(|w| AFTER_THE_NOUN.contains(&w))
}

/// True when `name` is `other` or `other` ends with it as whole words (`pan` heads `frying
/// pan`): a short mention of a longer name.
pub fn heads(name: &str, other: &str) -> bool {
    let a: Vec<String> = words(name).iter().map(|w| noun_lemma(w)).collect();
    let b: Vec<String> = words(other).iter().map(|w| noun_lemma(w)).collect();
    !a.is_empty() && a.len() <= b.len() && b[b.len() - a.len()..] == a[..]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nouns_lose_their_plural() {
        for (plural, singular) in [
            ("potatoes", "potato"),
            ("berries", "berry"),
            ("knives", "knife"),
            ("dishes", "dish"),
            ("eggs", "egg"),
            ("glass", "glass"),
            ("boxes", "box"),
            ("pan", "pan"),
        ] {
            assert_eq!(noun_lemma(plural), singular, "{plural}");
        }
    }

    #[test]
    fn verbs_reach_their_base_form() {
        for (form, base) in [
            ("frying", "fry"),
            ("fried", "fry"),
            ("fries", "fry"),
            ("cooking", "cook"),
            ("cooked", "cook"),
            ("making", "make"),
            ("baked", "bake"),
            ("chopped", "chop"),
            ("slicing", "slice"),
            ("boil", "boil"),
            ("stirring", "stir"),
            ("seasoned", "season"),
            ("stirred", "stir"),
        ] {
            assert_eq!(verb_lemma(form), base, "{form}");
        }
    }

    #[test]
    fn mentions_prefer_the_longest_name_and_accept_plurals() {
        let names = ["pan", "frying pan", "potato", "oil"];
        assert_eq!(
            mentions("Fry the potatoes in the frying pan", &names),
            ["frying pan", "potato"]
        );
        assert_eq!(mentions("Heat oil in a pan", &names), ["pan", "oil"]);
        assert!(mentions("Spoil nothing", &names).is_empty());
        // The modal verb is no can; the container is.
        let names = ["can", "bowl", "can opener"];
        assert_eq!(mentions("You can use the bowl", &names), ["bowl"]);
        assert!(mentions("It can't be done; which can be eaten", &names).is_empty());
        assert_eq!(mentions("Open the can of beans", &names), ["can"]);
        assert_eq!(mentions("Rinse two cans", &names), ["can"]);
        assert_eq!(mentions("Pour 1 can of milk", &names), ["can"]);
        assert_eq!(mentions("Use the can opener", &names), ["can opener"]);
        assert_eq!(mentions("Empty a can", &names), ["can"]);
        assert_eq!(mentions("dispose mango peel in trash can", &names), ["can"]);
        assert_eq!(
            mentions("Put the peel in the trash can and wash", &names),
            ["can"]
        );
        assert!(mentions("The bowl can be washed", &names) == ["bowl"]);
        assert!(mentions("so that you can", &names).is_empty());
        // "this" goes either way; "be" and "not" follow only the verb.
        assert!(mentions("add spices to recipe 'This can be done", &names).is_empty());
        assert!(mentions("each can be rinsed", &names).is_empty());
        assert_eq!(mentions("open this can of beans", &names), ["can"]);
        assert_eq!(mentions("rinse this can", &names), ["can"]);
        assert!(heads("pan", "frying pan"));
        assert!(!heads("frying pan", "pan"));
        assert!(!heads("pan", "saucepan"));
    }
}
