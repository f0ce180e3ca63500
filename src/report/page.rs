//! One self-contained HTML page: the template (`assets/page.html`), the stylesheet and the
//! script inlined, and the data as JSON in `<script type="application/json">` elements (one
//! for the page, one per transfer, parsed only when that transfer is opened, and one per
//! piece of data several transfers share: see [`SharedData`]).

use super::view::TransferView;
use super::ReportError;
use minijinja::{context, Environment, Value};
use serde::Serialize;
use serde_json::{Map, Value as Json};
use std::collections::HashMap;

const TEMPLATE: &str = include_str!("assets/page.html");
const CSS: &str = include_str!("assets/report.css");
const JS: &str = include_str!("assets/report.js");

/// A table of the run page: a caption, a header row and rows whose first cell names the row.
#[derive(Debug, Clone, Serialize)]
pub struct Table {
    /// The table element's id (tests and links find it by this).
    pub id: String,
    pub caption: String,
    pub note: Option<String>,
    pub header: Vec<String>,
    pub rows: Vec<Row>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// A machine-readable name for the row (`data-key`), e.g. the variant.
    pub key: Option<String>,
    pub cells: Vec<Cell>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub text: String,
    /// The number the text shows, unrounded (`data-value`).
    pub value: Option<f64>,
    /// A machine-readable column name (`data-col`).
    pub col: Option<String>,
}

impl Cell {
    pub fn text(text: impl Into<String>) -> Cell {
        Cell {
            text: text.into(),
            value: None,
            col: None,
        }
    }

    pub fn number(text: impl Into<String>, value: f64, col: impl Into<String>) -> Cell {
        Cell {
            text: text.into(),
            value: Some(value),
            col: Some(col.into()),
        }
    }
}

/// One line of the run page's list of transfers (index i opens `t-<i>`).
#[derive(Debug, Clone, Serialize)]
pub struct ListRow {
    pub pair: String,
    pub variant: String,
    pub inclusion: Option<f64>,
    /// The inclusion-ratio range of the summary tables the pair falls in (a filter choice).
    pub range: Option<String>,
    /// `None` when the run was not judged.
    pub success: Option<bool>,
    /// Names of the criteria that failed.
    pub failed: Vec<String>,
    /// The executor's failure kinds in this transfer.
    pub errors: Vec<String>,
    pub source_steps: usize,
    pub target_steps: usize,
}

/// Everything a page shows.
#[derive(Debug, Clone, Default)]
pub struct Page {
    pub title: String,
    pub subtitle: Vec<String>,
    /// Summary tables, in order (run pages).
    pub tables: Vec<Table>,
    /// An inline SVG figure (run pages).
    pub figure: Option<String>,
    /// The list (run pages); row i is transfer i.
    pub rows: Vec<ListRow>,
    pub transfers: Vec<TransferView>,
    /// The choices of the list's filters.
    pub variants: Vec<String>,
    pub ranges: Vec<String>,
    pub criteria: Vec<String>,
    pub error_kinds: Vec<String>,
}

#[derive(Serialize)]
struct PageData<'a> {
    kind: &'static str,
    title: &'a str,
    rows: &'a [ListRow],
}

/// JSON that can sit inside a `<script>` element: `<`, `>` and `&` written as `\u` escapes
/// (they occur only inside JSON strings, where the escapes mean the same).
pub fn script_json<T: Serialize>(value: &T) -> Result<String, ReportError> {
    let text = serde_json::to_string(value).map_err(|e| ReportError::Render(e.to_string()))?;
    Ok(text
        .replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026"))
}

impl Page {
    /// The page of one transfer (no list, no summary).
    pub fn single(view: TransferView) -> Page {
        Page {
            title: format!(
                "{} · {} · retask transfer",
                view.pair.as_deref().unwrap_or("transfer"),
                view.variant
            ),
            subtitle: vec![format!("model {}", view.model)],
            transfers: vec![view],
            ..Page::default()
        }
    }

    /// The HTML document.
    pub fn render(&self) -> Result<String, ReportError> {
        let kind = if self.rows.is_empty() && self.transfers.len() == 1 && self.tables.is_empty() {
            "transfer"
        } else {
            "run"
        };
        let data = script_json(&PageData {
            kind,
            title: &self.title,
            rows: &self.rows,
        })?;
        let mut shared = SharedData::default();
        let transfers = self
            .transfers
            .iter()
            .map(|t| shared.transfer_json(t).map(Value::from_safe_string))
            .collect::<Result<Vec<_>, _>>()?;
        let shared: Vec<Value> = shared
            .items
            .into_iter()
            .map(Value::from_safe_string)
            .collect();
        let mut env = Environment::new();
        env.add_template("page.html", TEMPLATE)
            .map_err(|e| ReportError::Render(e.to_string()))?;
        let template = env
            .get_template("page.html")
            .map_err(|e| ReportError::Render(e.to_string()))?;
        template
            .render(context! {
                version => env!("CARGO_PKG_VERSION"),
                kind,
                title => self.title,
                subtitle => self.subtitle,
                tables => self.tables,
                figure => self.figure.clone().map(Value::from_safe_string),
                variants => self.variants,
                ranges => self.ranges,
                criteria => self.criteria,
                error_kinds => self.error_kinds,
                data => Value::from_safe_string(data),
                transfers,
                shared,
                css => Value::from_safe_string(CSS.to_owned()),
                js => Value::from_safe_string(JS.to_owned()),
            })
            .map_err(|e| ReportError::Render(format!("{e:#}")))
    }
}

/// What transfers share, stored once: the scene graphs without their marks (every variant of
/// a pair has the same two scenes, and the pairs of one source video the same source scene).
/// A transfer's JSON names a scene by its index (`{"shared": k, "marks": ...}`, element
/// `s-<k>`) and keeps only its own marks. The world before the first step is the target scene
/// as the executor sees it, so it is written as what differs from that scene
/// (`{"from_scene": true, "open", "on", "objects", "drop", "agent"}`, see [`world_delta`]);
/// the script puts it all back together when the transfer is opened.
#[derive(Default)]
struct SharedData {
    index: HashMap<String, usize>,
    items: Vec<String>,
}

impl SharedData {
    fn share(&mut self, value: &Json) -> Result<Json, ReportError> {
        let text = script_json(value)?;
        let next = self.items.len();
        let k = *self.index.entry(text.clone()).or_insert(next);
        if k == next {
            self.items.push(text);
        }
        Ok(serde_json::json!({ "shared": k }))
    }

    /// A scene view as `{"shared": k, "marks": {id: {mark, note}}}`; returns the objects
    /// without marks (what `s-<k>` holds).
    fn scene(&mut self, scene: &mut Json) -> Result<Vec<Json>, ReportError> {
        let mut marks = Map::new();
        let mut objects = match scene.get_mut("objects").map(Json::take) {
            Some(Json::Array(objects)) => objects,
            _ => Vec::new(),
        };
        for object in &mut objects {
            let Some(fields) = object.as_object_mut() else {
                continue;
            };
            let mut own = Map::new();
            for key in ["mark", "note"] {
                match fields.remove(key) {
                    Some(Json::Null) | None => {}
                    Some(v) => {
                        own.insert(key.to_owned(), v);
                    }
                }
            }
            // Absent and null read the same to the script.
            fields.retain(|_, v| !v.is_null());
            if let (false, Some(Json::String(id))) = (own.is_empty(), fields.get("id")) {
                marks.insert(id.clone(), Json::Object(own));
            }
        }
        let objects = Json::Array(objects);
        let mut shared = self.share(&objects)?;
        shared["marks"] = Json::Object(marks);
        *scene = shared;
        match objects {
            Json::Array(objects) => Ok(objects),
            _ => Ok(Vec::new()),
        }
    }

    /// One transfer's JSON with its shared parts replaced by references.
    fn transfer_json(&mut self, view: &TransferView) -> Result<String, ReportError> {
        let mut value =
            serde_json::to_value(view).map_err(|e| ReportError::Render(e.to_string()))?;
        if let Some(scene) = value.get_mut("source_scene") {
            self.scene(scene)?;
        }
        let target = match value.get_mut("target_scene") {
            Some(scene) => self.scene(scene)?,
            None => Vec::new(),
        };
        if let Some(initial) = value.get_mut("plan").and_then(|p| p.get_mut("initial")) {
            if let Some(delta) = world_delta(initial, &target) {
                *initial = delta;
            }
        }
        script_json(&value)
    }
}

/// The executor's world before the first step as what differs from the target scene's
/// objects (`scene`, as the view serialises them): the world the script rebuilds from the
/// scene (each object once, first of an id wins: `name`, `origin: scene`, `place` from
/// `carrier` and `relation`, `states` from `state`) is overridden by `objects`, loses `drop`,
/// and gets the `open` and `on` flags. `None` when `world` is not a world.
fn world_delta(world: &Json, scene: &[Json]) -> Option<Json> {
    let objects = world.get("objects")?.as_object()?;
    let mut rebuilt = Map::new();
    for o in scene {
        let Some(id) = o.get("id").and_then(Json::as_str) else {
            continue;
        };
        if rebuilt.contains_key(id) {
            continue;
        }
        let place = match (
            o.get("carrier").and_then(Json::as_str),
            o.get("relation").and_then(Json::as_str),
        ) {
            (Some(carrier), Some(relation)) => serde_json::json!({ relation: carrier }),
            _ => Json::from("free"),
        };
        let mut w = serde_json::json!({"name": o.get("name"), "origin": "scene", "place": place});
        if let Some(state) = o.get("state") {
            w["states"] = serde_json::json!([state]);
        }
        rebuilt.insert(id.to_owned(), w);
    }
    let (mut open, mut on, mut own) = (Map::new(), Map::new(), Map::new());
    for (id, object) in objects {
        let mut object = object.clone();
        if let Some(fields) = object.as_object_mut() {
            if let Some(v) = fields.remove("open") {
                open.insert(id.clone(), v);
            }
            if let Some(v) = fields.remove("on") {
                on.insert(id.clone(), v);
            }
        }
        if rebuilt.get(id) != Some(&object) {
            own.insert(id.clone(), object);
        }
    }
    let drop: Vec<&String> = rebuilt
        .keys()
        .filter(|id| !objects.contains_key(*id))
        .collect();
    Some(serde_json::json!({
        "from_scene": true,
        "open": open,
        "on": on,
        "objects": own,
        "drop": drop,
        "agent": world.get("agent"),
    }))
}

/// One line of a figure.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    /// One value per x label, in percent; `None` where there is nothing to show.
    pub values: Vec<Option<f64>>,
}

/// A line chart as inline SVG: one line per series over the x labels, y from 0 to 100 %.
/// Lines differ in dash pattern and marker shape as well as colour, and each is labelled
/// at its end, so the figure reads without colour and without the table.
pub fn line_chart(title: &str, x_labels: &[String], series: &[Series]) -> String {
    const W: f64 = 640.0;
    const H: f64 = 320.0;
    const L: f64 = 48.0;
    const R: f64 = 150.0;
    const T: f64 = 16.0;
    const B: f64 = 40.0;
    const COLOURS: [&str; 6] = [
        "#0550ae", "#b42318", "#1a7f37", "#6639ba", "#8a5a00", "#57606a",
    ];
    const DASHES: [&str; 6] = ["", "6 3", "2 3", "8 3 2 3", "1 2", "10 4"];
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('"', "&quot;")
    };
    let n = x_labels.len().max(1);
    let x = |i: usize| {
        if n == 1 {
            L + (W - L - R) / 2.0
        } else {
            L + (W - L - R) * i as f64 / (n - 1) as f64
        }
    };
    let y = |v: f64| T + (H - T - B) * (1.0 - v.clamp(0.0, 100.0) / 100.0);
    let mut svg = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" height="{H}" role="img" aria-labelledby="fig-title"><title id="fig-title">{}</title>"#,
        esc(title)
    );
    for tick in [0.0, 25.0, 50.0, 75.0, 100.0] {
        svg += &format!(
            r##"<line x1="{L}" x2="{}" y1="{y0:.1}" y2="{y0:.1}" stroke="#d0d7de"/><text x="{}" y="{:.1}" text-anchor="end">{tick}%</text>"##,
            W - R,
            L - 6.0,
            y(tick) + 4.0,
            y0 = y(tick)
        );
    }
    for (i, label) in x_labels.iter().enumerate() {
        svg += &format!(
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#,
            x(i),
            H - B + 16.0,
            esc(label)
        );
    }
    svg += &format!(
        r#"<text x="{:.1}" y="{}" text-anchor="middle">inclusion ratio</text>"#,
        L + (W - L - R) / 2.0,
        H - 6.0
    );
    for (s, line) in series.iter().enumerate() {
        let colour = COLOURS[s % COLOURS.len()];
        let dash = DASHES[s % DASHES.len()];
        let points: Vec<(f64, f64)> = line
            .values
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.map(|v| (x(i), y(v))))
            .collect();
        if points.is_empty() {
            continue;
        }
        let path: Vec<String> = points
            .iter()
            .map(|(px, py)| format!("{px:.1},{py:.1}"))
            .collect();
        svg += &format!(
            r#"<polyline fill="none" stroke="{colour}" stroke-width="2" stroke-dasharray="{dash}" points="{}"><title>{}</title></polyline>"#,
            path.join(" "),
            esc(&line.name)
        );
        for (px, py) in &points {
            svg += &marker(s, *px, *py, colour);
        }
        let (lx, ly) = points[points.len() - 1];
        svg += &format!(
            r#"<text x="{:.1}" y="{:.1}" fill="{colour}">{}</text>"#,
            lx + 10.0,
            ly + 4.0 + 11.0 * (s as f64 - series.len() as f64 / 2.0) / 2.0,
            esc(&line.name)
        );
    }
    svg + "</svg>"
}

/// A marker of shape `s` (circle, square, triangle, diamond, cross, plus) at (x, y).
fn marker(s: usize, x: f64, y: f64, colour: &str) -> String {
    match s % 6 {
        0 => format!(r#"<circle cx="{x:.1}" cy="{y:.1}" r="4" fill="{colour}"/>"#),
        1 => format!(
            r#"<rect x="{:.1}" y="{:.1}" width="8" height="8" fill="{colour}"/>"#,
            x - 4.0,
            y - 4.0
        ),
        2 => format!(
            r#"<polygon points="{x:.1},{:.1} {:.1},{:.1} {:.1},{:.1}" fill="{colour}"/>"#,
            y - 5.0,
            x - 5.0,
            y + 4.0,
            x + 5.0,
            y + 4.0
        ),
        3 => format!(
            r#"<polygon points="{x:.1},{:.1} {:.1},{y:.1} {x:.1},{:.1} {:.1},{y:.1}" fill="{colour}"/>"#,
            y - 5.0,
            x + 5.0,
            y + 5.0,
            x - 5.0
        ),
        4 => format!(
            r#"<path d="M{:.1},{:.1}L{:.1},{:.1}M{:.1},{:.1}L{:.1},{:.1}" stroke="{colour}" stroke-width="2"/>"#,
            x - 4.0,
            y - 4.0,
            x + 4.0,
            y + 4.0,
            x - 4.0,
            y + 4.0,
            x + 4.0,
            y - 4.0
        ),
        _ => format!(
            r#"<path d="M{:.1},{y:.1}L{:.1},{y:.1}M{x:.1},{:.1}L{x:.1},{:.1}" stroke="{colour}" stroke-width="2"/>"#,
            x - 5.0,
            x + 5.0,
            y - 5.0,
            y + 5.0
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_json_cannot_close_the_script_element() {
        let text = script_json(&serde_json::json!({"s": "</script><!-- & >"})).unwrap();
        assert!(!text.contains('<') && !text.contains('>') && !text.contains('&'));
        let back: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(back["s"], "</script><!-- & >");
    }

    #[test]
    fn shared_data_is_stored_once_and_marks_stay_with_their_transfer() {
        let mut shared = SharedData::default();
        let scene = |mark: Json| {
            serde_json::json!({"objects": [
                {"id": "pan", "name": "pan", "carrier": null, "mark": mark, "note": null},
                {"id": "egg", "name": "egg", "carrier": "pan", "mark": null, "note": null}
            ]})
        };
        let mut a = scene(Json::Null);
        let mut b = scene(serde_json::json!("missing"));
        shared.scene(&mut a).unwrap();
        shared.scene(&mut b).unwrap();
        assert_eq!(shared.items.len(), 1);
        assert_eq!(a, serde_json::json!({"shared": 0, "marks": {}}));
        assert_eq!(
            b,
            serde_json::json!({"shared": 0, "marks": {"pan": {"mark": "missing"}}})
        );
        let base: Json = serde_json::from_str(&shared.items[0]).unwrap();
        assert_eq!(
            base,
            serde_json::json!([{"id": "pan", "name": "pan"}, {"id": "egg", "name": "egg", "carrier": "pan"}])
        );
    }

    #[test]
    fn the_initial_world_is_written_as_what_differs_from_the_scene() {
        let scene = vec![
            serde_json::json!({"id": "fridge", "name": "fridge", "state": "closed"}),
            serde_json::json!({"id": "egg", "name": "egg", "carrier": "fridge", "relation": "in"}),
            serde_json::json!({"id": "pan", "name": "pan", "carrier": "egg", "relation": "on"}),
        ];
        let world = serde_json::json!({
            "objects": {
                "fridge": {"name": "fridge", "origin": "scene", "place": "free", "open": false, "states": ["closed"]},
                "egg": {"name": "egg", "origin": "scene", "place": {"in": "fridge"}},
                // The executor dropped an unsound edge: the pan stands free.
                "pan": {"name": "pan", "origin": "scene", "place": "free"}
            },
            "agent": {"at": null}
        });
        let delta = world_delta(&world, &scene).unwrap();
        assert_eq!(
            delta,
            serde_json::json!({
                "from_scene": true,
                "open": {"fridge": false},
                "on": {},
                "objects": {"pan": {"name": "pan", "origin": "scene", "place": "free"}},
                "drop": [],
                "agent": {"at": null}
            })
        );
        assert_eq!(world_delta(&serde_json::json!({"x": 1}), &scene), None);
    }

    #[test]
    fn the_chart_labels_every_series_and_skips_missing_points() {
        let svg = line_chart(
            "t",
            &["0–0.33".into(), "0.33–0.67".into()],
            &[
                Series {
                    name: "direct".into(),
                    values: vec![Some(50.0), None],
                },
                Series {
                    name: "a<b".into(),
                    values: vec![None, None],
                },
            ],
        );
        assert!(svg.contains(">direct</text>"));
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(!svg.contains("a<b"));
    }
}
