//! `calls.jsonl`: the model calls of the batch in flight, so a run killed in the middle of a
//! batch resumes it without computing again what it had computed.
//!
//! Records land in `results.jsonl` when a batch's chains finish, and one batch of the full
//! run takes twenty minutes; without this file a kill (Ctrl-C, kill -9, a machine handed back)
//! threw those minutes away. Every successful generation of the batch is appended here and
//! fsynced as it comes back; a resumed run answers a call found here from the file instead of
//! the model. Decoding is deterministic (greedy, and the same bits in any batch), so an
//! answer from the file is the answer the model would give: records come out as an
//! uninterrupted run writes them, all but the fields [`EvalRecord::reproducible_part`]
//! leaves out (timings, and prompt tokens reused from a prefix cache that is cold after a
//! restart). The file is emptied once a batch's records are in `results.jsonl`, so it holds
//! at most one batch.
//!
//! A call is keyed by the sha256 of the model file's sha256 and the whole request (prompt,
//! grammar, sampling options and seed): a stale file from another model or prompt is never
//! answered from, only emptied.
//!
//! [`EvalRecord::reproducible_part`]: crate::eval::EvalRecord::reproducible_part

use crate::engine::{GenerateRequest, Generation, Prompt, TextGenerator};
use crate::eval::error::EvalError;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The file name inside an output directory.
pub const CALLS_FILE: &str = "calls.jsonl";

#[derive(Serialize, Deserialize)]
struct Entry {
    key: String,
    generation: Generation,
}

/// The journal of one output directory.
pub struct CallJournal {
    path: PathBuf,
    file: File,
    model_sha256: String,
    answers: HashMap<String, Generation>,
    /// Calls answered from the file since it was opened.
    pub replayed: usize,
}

impl CallJournal {
    /// Opens `dir/calls.jsonl`, reading what an interrupted run left there. A torn last line
    /// (a kill in the middle of a write) is cut off; so is a line that does not parse, since
    /// the file is a cache: a call it lacks is computed again.
    pub fn open(dir: &Path, model_sha256: &str) -> Result<CallJournal, EvalError> {
        std::fs::create_dir_all(dir).map_err(EvalError::io(dir))?;
        let path = dir.join(CALLS_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            // Not UTF-8 (a torn multi-byte write cannot make that, an editor can): start over.
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => String::new(),
            Err(e) => return Err(EvalError::io(&path)(e)),
        };
        let mut answers = HashMap::new();
        let mut valid = 0u64;
        for line in text.split_inclusive('\n') {
            let Some(entry) = line
                .strip_suffix('\n')
                .and_then(|l| serde_json::from_str::<Entry>(l).ok())
            else {
                break;
            };
            valid += line.len() as u64;
            answers.insert(entry.key, entry.generation);
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(EvalError::io(&path))?;
        if valid < text.len() as u64 {
            file.set_len(valid).map_err(EvalError::io(&path))?;
        }
        Ok(CallJournal {
            path,
            file,
            model_sha256: model_sha256.to_owned(),
            answers,
            replayed: 0,
        })
    }

    /// Calls the file holds.
    pub fn len(&self) -> usize {
        self.answers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.answers.is_empty()
    }

    fn key(&self, request: &GenerateRequest) -> String {
        let mut hash = Sha256::new();
        hash.update(self.model_sha256.as_bytes());
        hash.update([0]);
        hash.update(serde_json::to_vec(request).expect("requests serialize"));
        format!("{:x}", hash.finalize())
    }

    fn answer(&mut self, request: &GenerateRequest) -> Option<Generation> {
        let found = self.answers.get(&self.key(request)).cloned();
        self.replayed += usize::from(found.is_some());
        found
    }

    /// Appends one answer and makes it durable.
    fn record(
        &mut self,
        request: &GenerateRequest,
        generation: &Generation,
    ) -> std::io::Result<()> {
        let entry = Entry {
            key: self.key(request),
            generation: generation.clone(),
        };
        let mut line = serde_json::to_string(&entry).expect("generations serialize");
        line.push('\n');
        self.file.write_all(line.as_bytes())?;
        self.file.sync_data()?;
        self.answers.insert(entry.key, entry.generation);
        Ok(())
    }

    /// Empties the file (its batch's records are in `results.jsonl`).
    pub fn clear(&mut self) -> Result<(), EvalError> {
        self.file
            .set_len(0)
            .and_then(|()| self.file.sync_all())
            .map_err(EvalError::io(&self.path))?;
        self.answers.clear();
        Ok(())
    }
}

/// A generator that answers from a [`CallJournal`] where it can and journals what it computes.
pub struct JournaledGenerator<'a> {
    inner: &'a mut dyn TextGenerator,
    journal: &'a mut CallJournal,
    /// The first failed write: the run stops with it after the batch (the generations
    /// themselves are fine; only the journal's promise is broken).
    failed: Option<std::io::Error>,
}

impl<'a> JournaledGenerator<'a> {
    pub fn new(inner: &'a mut dyn TextGenerator, journal: &'a mut CallJournal) -> Self {
        JournaledGenerator {
            inner,
            journal,
            failed: None,
        }
    }

    /// The first write to the journal that failed, as an error naming the file.
    pub fn finish(self) -> Result<(), EvalError> {
        match self.failed {
            Some(e) => Err(EvalError::io(&self.journal.path)(e)),
            None => Ok(()),
        }
    }

    fn keep(&mut self, request: &GenerateRequest, generation: &Generation) {
        if let Err(e) = self.journal.record(request, generation) {
            self.failed.get_or_insert(e);
        }
    }
}

impl TextGenerator for JournaledGenerator<'_> {
    fn model_id(&self) -> &str {
        self.inner.model_id()
    }

    fn generate(&mut self, request: &GenerateRequest) -> crate::engine::error::Result<Generation> {
        if let Some(g) = self.journal.answer(request) {
            return Ok(g);
        }
        let generation = self.inner.generate(request)?;
        self.keep(request, &generation);
        Ok(generation)
    }

    fn generate_batch(
        &mut self,
        requests: &[GenerateRequest],
    ) -> crate::engine::error::Result<Vec<Generation>> {
        let mut answers: Vec<Option<Generation>> =
            requests.iter().map(|r| self.journal.answer(r)).collect();
        let missing: Vec<usize> = (0..requests.len())
            .filter(|&i| answers[i].is_none())
            .collect();
        if !missing.is_empty() {
            let asked: Vec<GenerateRequest> =
                missing.iter().map(|&i| requests[i].clone()).collect();
            let computed = self.inner.generate_batch(&asked)?;
            for (&i, generation) in missing.iter().zip(computed) {
                self.keep(&requests[i], &generation);
                answers[i] = Some(generation);
            }
        }
        Ok(answers
            .into_iter()
            .map(|a| a.expect("every request answered"))
            .collect())
    }

    fn generate_streaming(
        &mut self,
        request: &GenerateRequest,
        on_text: &mut dyn FnMut(&str),
    ) -> crate::engine::error::Result<Generation> {
        if let Some(g) = self.journal.answer(request) {
            on_text(&g.text);
            return Ok(g);
        }
        let generation = self.inner.generate_streaming(request, on_text)?;
        self.keep(request, &generation);
        Ok(generation)
    }

    fn context_length(&self) -> Option<usize> {
        self.inner.context_length()
    }

    fn count_prompt_tokens(&self, prompt: &Prompt) -> crate::engine::error::Result<Option<usize>> {
        self.inner.count_prompt_tokens(prompt)
    }

    fn reserve_prefix_cache(&mut self, conversations: usize) {
        self.inner.reserve_prefix_cache(conversations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{GenerateOptions, GenerationStats, StopReason};

    fn request(text: &str) -> GenerateRequest {
        GenerateRequest {
            prompt: Prompt::Raw(text.into()),
            options: GenerateOptions::default(),
        }
    }

    fn generation(text: &str) -> Generation {
        Generation {
            text: text.into(),
            tokens: vec![1, 2, 3],
            stats: GenerationStats {
                prompt_tokens: 7,
                reused_prompt_tokens: 2,
                generated_tokens: 3,
                forced_tokens: 1,
                prompt_seconds: 0.125,
                decode_seconds: 1.0 / 3.0,
                constraint_seconds: 0.0,
                constraint_us_per_token: vec![0.1, 2.5],
                sparse_logit_tokens: 1,
                stop_reason: StopReason::ConstraintComplete,
            },
        }
    }

    #[test]
    fn answers_survive_a_reopen_bit_for_bit_and_only_for_their_model() {
        let dir = tempfile::tempdir().unwrap();
        let mut journal = CallJournal::open(dir.path(), "aaaa").unwrap();
        journal.record(&request("one"), &generation("1")).unwrap();
        journal.record(&request("two"), &generation("2")).unwrap();
        drop(journal);
        let mut journal = CallJournal::open(dir.path(), "aaaa").unwrap();
        assert_eq!(journal.len(), 2);
        assert_eq!(journal.answer(&request("two")), Some(generation("2")));
        assert_eq!(journal.answer(&request("three")), None);
        assert_eq!(journal.replayed, 1);
        // Another model's run is never answered from this file.
        let mut other = CallJournal::open(dir.path(), "bbbb").unwrap();
        assert_eq!(other.answer(&request("one")), None);
    }

    #[test]
    fn a_torn_or_garbled_tail_is_cut_off_and_clear_empties_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut journal = CallJournal::open(dir.path(), "aaaa").unwrap();
        journal.record(&request("one"), &generation("1")).unwrap();
        drop(journal);
        let path = dir.path().join(CALLS_FILE);
        let whole = std::fs::read_to_string(&path).unwrap();
        for tail in [&whole[..whole.len() / 2], "not json\n"] {
            std::fs::write(&path, format!("{whole}{tail}")).unwrap();
            let mut journal = CallJournal::open(dir.path(), "aaaa").unwrap();
            assert_eq!(journal.len(), 1);
            assert_eq!(std::fs::read_to_string(&path).unwrap(), whole);
            journal.record(&request("two"), &generation("2")).unwrap();
            drop(journal);
            assert_eq!(CallJournal::open(dir.path(), "aaaa").unwrap().len(), 2);
            std::fs::write(&path, &whole).unwrap();
        }
        let mut journal = CallJournal::open(dir.path(), "aaaa").unwrap();
        journal.clear().unwrap();
        assert!(journal.is_empty());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0);
        journal.record(&request("two"), &generation("2")).unwrap();
        drop(journal);
        assert_eq!(CallJournal::open(dir.path(), "aaaa").unwrap().len(), 1);
    }
}
