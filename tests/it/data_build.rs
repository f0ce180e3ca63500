//! `retask data build` reproduces the committed derived files exactly and never writes the
//! hand-made ones (gold graphs, requirements, knowledge).

use retask::data::build::{build, BuildConfig};
use retask::data::layout::Layout;

#[test]
fn rebuilding_changes_nothing_and_spares_gold_files() {
    let (_guard, data) = crate::support::data::scratch_copy();
    let layout = Layout::new(&data);
    // Derived files removed or damaged come back; a gold file edited by hand stays as it is.
    std::fs::remove_file(layout.lexicon()).unwrap();
    std::fs::remove_dir_all(layout.silver_dir()).unwrap();
    std::fs::write(layout.split(), "{}").unwrap();
    let gold = crate::support::data::first_gold(&data);
    let edited = std::fs::read_to_string(&gold)
        .unwrap()
        .replace("\"notes\": \"", "\"notes\": \"(edited by a reviewer) ");
    std::fs::write(&gold, &edited).unwrap();

    let report = build(&layout, &BuildConfig::default()).unwrap();
    assert_eq!(report.records, 134);
    assert_eq!(report.silver, 134);
    assert_eq!(report.gold, 100);
    assert_eq!(report.pairs, 600);
    assert!(report.pairs_skipped.is_none());
    assert_eq!(
        std::fs::read_to_string(&gold).unwrap(),
        edited,
        "build wrote a gold file"
    );

    // Everything derived is byte-identical to the committed dataset again.
    let committed = Layout::new(crate::support::data::committed());
    for (ours, theirs) in [
        (layout.records(), committed.records()),
        (layout.split(), committed.split()),
        (layout.lexicon(), committed.lexicon()),
        (layout.pairs(), committed.pairs()),
    ] {
        assert!(
            std::fs::read(&ours).unwrap() == std::fs::read(&theirs).unwrap(),
            "{} differs",
            ours.display()
        );
    }
    for entry in std::fs::read_dir(committed.silver_dir()).unwrap() {
        let path = entry.unwrap().path();
        let ours = layout.silver_dir().join(path.file_name().unwrap());
        assert!(
            std::fs::read(&ours).unwrap() == std::fs::read(&path).unwrap(),
            "{} differs",
            ours.display()
        );
    }
    // A second build has nothing to do.
    let again = build(&layout, &BuildConfig::default()).unwrap();
    assert_eq!(again.files_changed, 0);
}
