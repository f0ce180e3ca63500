//! The committed dataset is valid and current: schemas match the Rust types, every file
//! validates against its schema and the semantic rules, and the loader sees what the issue
//! promises (134 records, 100 evaluation videos with gold graphs and requirements, 600 pairs).

use retask::data::layout::Layout;
use retask::data::schema::stale_schemas;
use retask::data::{check::check_dataset, Dataset, Tier};

#[test]
fn committed_schemas_match_the_rust_types() {
    let stale = stale_schemas(&Layout::new(crate::support::data::committed()));
    assert!(
        stale.is_empty(),
        "regenerate with `retask data build`: {stale:?}"
    );
}

#[test]
fn every_committed_file_is_valid() {
    let report = check_dataset(&crate::support::data::committed());
    let errors: Vec<String> = report.errors.iter().map(|e| e.to_string()).collect();
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    // records + split + vocabulary + substitutions + lexicon + pairs + 134 silver + 100 gold
    // + 100 requirements
    assert_eq!(report.files, 6 + 134 + 100 + 100);
    assert_eq!(report.documents, report.files - 2 + 134 + 600);
}

#[test]
fn the_dataset_has_the_promised_shape() {
    let data = Dataset::load_default().unwrap();
    assert_eq!(data.records.len(), 134);
    assert_eq!(data.split.eval.len(), 100);
    assert_eq!(data.split.retrieval.len(), 34);
    assert_eq!(data.silver.len(), 134);
    assert!(data
        .gold
        .values()
        .all(|g| g.tier == Tier::Gold && g.notes.is_some()));
    for id in &data.split.eval {
        assert!(data.gold.contains_key(id), "no gold for {id}");
        assert!(
            data.requirements.contains_key(id),
            "no requirements for {id}"
        );
        assert_eq!(data.pairs_of(id).count(), 6);
        // every object S mentions is in the initial graph
        let gold = &data.gold[id];
        assert_eq!(
            gold.action_objects.len(),
            data.record(id).unwrap().actions().len()
        );
        for object in gold.sequence_object_ids() {
            assert!(
                gold.initial.node(object).is_some(),
                "{id}: {object} missing from G"
            );
        }
    }
    assert_eq!(data.pairs.len(), 600);
    for section in ["ingredient", "tool", "furniture"] {
        let category = retask::data::ObjectCategory::parse(section).unwrap();
        assert!(data.lexicon.of_category(category).count() > 0);
    }
}

#[test]
fn action_sequences_follow_the_documented_definition() {
    let data = Dataset::load_default().unwrap();
    let lengths: Vec<f64> = data
        .eval_records()
        .map(|r| r.actions().len() as f64)
        .collect();
    assert!(lengths.iter().all(|&n| (2.0..=40.0).contains(&n)));
    for record in &data.records {
        let actions = record.actions();
        // merged actions never repeat back to back, and never include irrelevant steps
        for pair in actions.windows(2) {
            assert_ne!(
                retask::data::goalstep::action_key(&pair[0].text),
                retask::data::goalstep::action_key(&pair[1].text)
            );
        }
        for action in &actions {
            for &s in &action.steps {
                assert_ne!(
                    record.steps[s].relevance,
                    retask::data::Relevance::Irrelevant
                );
            }
        }
    }
}
