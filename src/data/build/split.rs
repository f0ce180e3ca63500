//! Drawing the fixed evaluation / retrieval split.
//!
//! Rule: a record is an evaluation *candidate* when its action sequence S has between
//! [`MIN_ACTIONS`] and [`MAX_ACTIONS`] actions (a single action cannot be re-sequenced, and
//! longer sources do not fit the small local models' context next to a target scene; the
//! paper's sources average 10.7 ± 7.6 actions). Candidates beyond the [`EVAL_SIZE`] needed go to
//! retrieval, apportioned over goal categories by the largest-remainder method so that every
//! large category keeps evaluation and retrieval examples. Within a category, records are
//! ordered by SHA-256 of `"<seed>:<video_id>"`, and the first ones in that order go to
//! retrieval. Every record that is not a candidate goes to retrieval.

use crate::data::goalstep::GoalStepRecord;
use crate::data::split::Split;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// Number of evaluation videos, as in the paper.
pub const EVAL_SIZE: usize = 100;
/// Fewest actions in S for an evaluation video.
pub const MIN_ACTIONS: usize = 2;
/// Most actions in S for an evaluation video.
pub const MAX_ACTIONS: usize = 40;

/// A stable pseudo-random key for ordering a video under a seed.
pub fn seeded_key(seed: u64, video_id: &str) -> [u8; 32] {
    Sha256::digest(format!("{seed}:{video_id}").as_bytes()).into()
}

/// Draws the split (see the module docs). `None` when fewer than [`EVAL_SIZE`] records qualify.
pub fn draw_split(records: &[GoalStepRecord], seed: u64) -> Option<Split> {
    let is_candidate =
        |r: &&GoalStepRecord| (MIN_ACTIONS..=MAX_ACTIONS).contains(&r.actions().len());
    let candidates: Vec<&GoalStepRecord> = records.iter().filter(is_candidate).collect();
    if candidates.len() < EVAL_SIZE {
        return None;
    }
    let mut by_category: BTreeMap<&str, Vec<&GoalStepRecord>> = BTreeMap::new();
    for r in &candidates {
        by_category.entry(&r.goal_category).or_default().push(r);
    }
    for group in by_category.values_mut() {
        group.sort_by_key(|r| seeded_key(seed, &r.video_id));
    }
    // Largest-remainder apportionment of the surplus candidates to retrieval.
    let surplus = candidates.len() - EVAL_SIZE;
    let total = candidates.len();
    let mut quota: BTreeMap<&str, usize> = BTreeMap::new();
    let mut remainders: Vec<(usize, &str)> = Vec::new();
    for (category, group) in &by_category {
        let exact = surplus * group.len();
        quota.insert(category, exact / total);
        remainders.push((exact % total, category));
    }
    let assigned: usize = quota.values().sum();
    remainders.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(b.1)));
    for (_, category) in remainders.into_iter().take(surplus - assigned) {
        *quota.get_mut(category).expect("every category has a quota") += 1;
    }
    let mut eval = Vec::new();
    let mut retrieval: Vec<String> = records
        .iter()
        .filter(|r| !is_candidate(r))
        .map(|r| r.video_id.clone())
        .collect();
    for (category, group) in &by_category {
        let k = quota[category];
        retrieval.extend(group[..k].iter().map(|r| r.video_id.clone()));
        eval.extend(group[k..].iter().map(|r| r.video_id.clone()));
    }
    eval.sort();
    retrieval.sort();
    Some(Split {
        rule: format!(
            "Evaluation candidates have {MIN_ACTIONS}..={MAX_ACTIONS} actions in S; the {surplus} \
             candidates beyond {EVAL_SIZE} go to retrieval, apportioned over goal categories by \
             largest remainders, taking within each category the first videos in SHA-256 order \
             of \"<seed>:<video_id>\"; all other records go to retrieval."
        ),
        seed,
        eval,
        retrieval,
    })
}
