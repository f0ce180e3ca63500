//! Reading the Ego4D GoalStep source file (`goalstep_valid.json`, MIT) into
//! [`GoalStepRecord`]s.
//!
//! Kept: video uid, goal category and description, the goal segment's times, and every step
//! and sub-step with description, category, times, relevance and the `is_continued` flag.
//! Dropped: the wikiHow URL, the free-text `summary` lists and `is_procedural`, which the
//! pipeline does not use. Two repairs, both counted in [`ConversionReport`]:
//! - steps are sorted by start time (two videos list a few steps out of order);
//! - a segment without `is_relevant` (one step in the release) is taken as `unsure`, and one
//!   without `is_continued` as not continued.
//!
//! `goalstep_test.json` is not used: it has no goals, categories, times or sub-steps, and its
//! step lists are aggregated (each description once, with a segment count), so they are not
//! action sequences in time order.

use crate::data::goalstep::{GoalStepRecord, Relevance, Step, SubStep};
use crate::data::DataError;
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
struct SourceFile {
    videos: Vec<SourceVideo>,
}

#[derive(Deserialize)]
struct SourceVideo {
    video_uid: String,
    start_time: f64,
    end_time: f64,
    goal_category: String,
    goal_description: String,
    #[serde(default)]
    segments: Vec<SourceSegment>,
}

#[derive(Deserialize)]
struct SourceSegment {
    start_time: f64,
    end_time: f64,
    step_category: String,
    step_description: String,
    #[serde(default)]
    is_continued: Option<bool>,
    #[serde(default)]
    is_relevant: Option<String>,
    #[serde(default)]
    segments: Vec<SourceSegment>,
}

/// What the conversion had to repair.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ConversionReport {
    pub videos: usize,
    /// Videos whose steps were re-sorted by start time.
    pub resorted_videos: usize,
    /// Segments without `is_relevant`, taken as `unsure`.
    pub missing_relevance: usize,
}

fn relevance(
    path: &Path,
    value: Option<&str>,
    report: &mut ConversionReport,
) -> Result<Relevance, DataError> {
    Ok(match value {
        Some("essential") => Relevance::Essential,
        Some("optional") => Relevance::Optional,
        Some("irrelevant") => Relevance::Irrelevant,
        Some("unsure") => Relevance::Unsure,
        None => {
            report.missing_relevance += 1;
            Relevance::Unsure
        }
        Some(other) => {
            return Err(DataError::Source {
                path: path.to_path_buf(),
                problem: format!("unknown is_relevant value `{other}`"),
            })
        }
    })
}

/// Parses `goalstep_valid.json` into one record per video, in file order.
pub fn read_goalstep(path: &Path) -> Result<(Vec<GoalStepRecord>, ConversionReport), DataError> {
    let source: SourceFile = crate::data::io::read_json(path)?;
    let mut report = ConversionReport::default();
    let mut records = Vec::with_capacity(source.videos.len());
    for video in source.videos {
        let mut steps = Vec::with_capacity(video.segments.len());
        for segment in &video.segments {
            let mut substeps = Vec::with_capacity(segment.segments.len());
            for sub in &segment.segments {
                substeps.push(SubStep {
                    description: sub.step_description.trim().to_string(),
                    category: sub.step_category.clone(),
                    start: sub.start_time,
                    end: sub.end_time,
                    relevance: relevance(path, sub.is_relevant.as_deref(), &mut report)?,
                    continued: sub.is_continued.unwrap_or(false),
                });
            }
            substeps.sort_by(|a, b| a.start.total_cmp(&b.start));
            steps.push(Step {
                description: segment.step_description.trim().to_string(),
                category: segment.step_category.clone(),
                start: segment.start_time,
                end: segment.end_time,
                relevance: relevance(path, segment.is_relevant.as_deref(), &mut report)?,
                continued: segment.is_continued.unwrap_or(false),
                substeps,
            });
        }
        if !steps.windows(2).all(|w| w[0].start <= w[1].start) {
            report.resorted_videos += 1;
            steps.sort_by(|a, b| a.start.total_cmp(&b.start).then(a.end.total_cmp(&b.end)));
        }
        records.push(GoalStepRecord {
            video_id: video.video_uid,
            goal_category: video.goal_category,
            goal_description: video.goal_description.trim().to_string(),
            start: video.start_time,
            end: video.end_time,
            steps,
        });
        report.videos += 1;
    }
    Ok((records, report))
}
