//! The floor figure the evaluation quotes: the share of feasible pairs in which the trivial
//! same-parent rule fills every role. Recomputed here from the raw JSON files with its own
//! class-path logic, compared with `retask::data::baseline`, and checked against the numbers
//! `data/README.md` states.

use retask::data::baseline::floor_figure;
use retask::data::Dataset;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn covers(class: &str, path: &str) -> bool {
    path == class || path.starts_with(&format!("{class}/"))
}

fn parent(path: &str) -> &str {
    &path[..path.rfind('/').unwrap()]
}

/// (feasible pairs, filled) from the raw files.
fn recompute(dir: &Path) -> (usize, usize) {
    let class_path: BTreeMap<String, String> = json(&dir.join("lexicon.json"))["entries"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["name"].as_str().unwrap().to_string(),
                e["class_path"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let classes: BTreeMap<String, Vec<String>> = json(&dir.join("knowledge/substitutions.json"))
        ["classes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["id"].as_str().unwrap().to_string(),
                c["members"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|m| m.as_str().unwrap().to_string())
                    .collect(),
            )
        })
        .collect();
    let (mut feasible, mut filled) = (0, 0);
    for line in std::fs::read_to_string(dir.join("pairs.jsonl"))
        .unwrap()
        .lines()
    {
        let pair: Value = serde_json::from_str(line).unwrap();
        if !pair["feasible"].as_bool().unwrap() {
            continue;
        }
        feasible += 1;
        let names: Vec<&str> = pair["target_scene"]["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n["name"].as_str().unwrap())
            .collect();
        let source = pair["source_video"].as_str().unwrap();
        let req = json(&dir.join(format!("requirements/{source}.json")));
        let all = req["roles"].as_array().unwrap().iter().all(|role| {
            let ok = |name: &str| {
                role["acceptable"].as_array().unwrap().iter().any(|c| {
                    classes[c.as_str().unwrap()]
                        .iter()
                        .any(|m| covers(m, &class_path[name]))
                })
            };
            role["source_objects"].as_array().unwrap().iter().any(|s| {
                let s = s.as_str().unwrap();
                if names.contains(&s) {
                    return ok(s);
                }
                names
                    .iter()
                    .any(|n| parent(&class_path[*n]) == parent(&class_path[s]) && ok(n))
            })
        });
        filled += usize::from(all);
    }
    (feasible, filled)
}

#[test]
fn the_floor_figure_is_what_the_files_say_and_what_the_readme_quotes() {
    let dir = crate::support::data::committed();
    let data = Dataset::load_default().unwrap();
    let figure = floor_figure(&data);
    assert_eq!(figure.total(|_| true), recompute(&dir));
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    for quoted in [
        format!("{:.1} %", 100.0 * figure.share()),
        format!("{:.1} %", 100.0 * figure.share_below_full()),
        format!("{:.1} %", 100.0 * figure.share_needing_substitute()),
    ] {
        assert!(
            readme.contains(&quoted),
            "data/README.md does not quote the floor figure {quoted}; update it from \
             `retask data stats`"
        );
    }
}
