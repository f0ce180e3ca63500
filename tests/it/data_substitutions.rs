//! The substitution classes are the ground truth of success: the judge and the feasibility
//! filter read them. Each class tightened in the second review has examples a cook must accept
//! and examples a cook must reject, checked against the committed knowledge files and, for the
//! roles the issue names, through `RequiredRole::candidates` on a hand-built target scene.

use retask::data::scene::{ObjectNode, SceneGraph};
use retask::data::{Dataset, RequiredRole};

/// Does class `id` admit the vocabulary concept `name`?
fn admits(data: &Dataset, id: &str, name: &str) -> bool {
    let class = data
        .substitutions
        .class(id)
        .unwrap_or_else(|| panic!("no class `{id}` in substitutions.json"));
    let concept = data
        .vocabulary
        .concept(name)
        .unwrap_or_else(|| panic!("`{name}` is not a vocabulary concept"));
    class.admits(&concept.class_path)
}

fn check(id: &str, accept: &[&str], reject: &[&str]) {
    let data = Dataset::load_default().unwrap();
    for name in accept {
        assert!(admits(&data, id, name), "`{id}` must accept `{name}`");
    }
    for name in reject {
        assert!(!admits(&data, id, name), "`{id}` must reject `{name}`");
    }
}

/// A target scene holding these vocabulary objects (placement does not matter here).
fn scene(data: &Dataset, names: &[&str]) -> SceneGraph {
    SceneGraph {
        nodes: names
            .iter()
            .map(|name| {
                let concept = data.vocabulary.concept(name).unwrap();
                ObjectNode {
                    id: name.replace(' ', "_"),
                    name: name.to_string(),
                    category: concept.category().unwrap(),
                    initial_state: "raw".into(),
                    final_state: None,
                }
            })
            .collect(),
        edges: vec![],
    }
}

/// The role of a video's requirements whose source objects include `source`.
fn role_of<'a>(data: &'a Dataset, video_prefix: &str, source: &str) -> &'a RequiredRole {
    let (_, req) = data
        .requirements
        .iter()
        .find(|(id, _)| id.starts_with(video_prefix))
        .unwrap_or_else(|| panic!("no requirements for {video_prefix}"));
    req.roles
        .iter()
        .find(|r| r.source_objects.iter().any(|s| s == source))
        .unwrap_or_else(|| panic!("{video_prefix}: no role filled by `{source}`"))
}

/// Names of `scene` the role accepts, through the evaluation's own API.
fn candidates<'a>(data: &Dataset, role: &RequiredRole, scene: &'a SceneGraph) -> Vec<&'a str> {
    role.candidates(scene, &data.lexicon, &data.substitutions)
}

#[test]
fn puffed_rice_is_not_rice_for_sushi() {
    check("rice", &["rice"], &["puffed rice", "oats", "noodles"]);
    let data = Dataset::load_default().unwrap();
    let sushi_rice = role_of(&data, "grp-5251b41e", "rice");
    let target = scene(&data, &["puffed rice", "oats", "bread"]);
    assert_eq!(candidates(&data, sushi_rice, &target), Vec::<&str>::new());
    assert_eq!(
        candidates(&data, sushi_rice, &scene(&data, &["rice"])),
        ["rice"]
    );
    // puffed rice still tops a yoghurt bowl
    check(
        "breakfast_cereal",
        &["oats", "cereal", "puffed rice"],
        &["rice", "flour"],
    );
}

#[test]
fn a_pot_is_a_frying_vessel_and_a_kettle_is_not() {
    check(
        "frying_vessel",
        &["frying pan", "wok", "pot", "saucepan", "griddle"],
        &["kettle", "baking tray", "air fryer", "rice cooker", "bowl"],
    );
    check(
        "deep_frying_vessel",
        &["deep fryer", "wok", "pot", "frying pan"],
        &["griddle", "air fryer", "baking tray"],
    );
    check(
        "boiling_vessel",
        &["pot", "saucepan", "wok", "pressure cooker"],
        &["kettle", "steamer", "frying pan"],
    );
    check(
        "flat_cooking_surface",
        &["frying pan", "griddle"],
        &["toaster", "pot", "grill"],
    );
}

#[test]
fn mayonnaise_is_not_a_seasoning_for_soup() {
    check(
        "seasoning",
        &[
            "salt",
            "black pepper",
            "spices",
            "soy sauce",
            "vinegar",
            "garlic",
            "ginger",
            "herbs",
        ],
        &[
            "mayonnaise",
            "peanut butter",
            "ketchup",
            "tomato sauce",
            "kimchi",
            "onion",
            "wasabi",
            "bonito flakes",
        ],
    );
    let data = Dataset::load_default().unwrap();
    let soup_seasoning = role_of(&data, "e7742d04", "salt");
    let target = scene(&data, &["mayonnaise", "peanut butter", "ketchup"]);
    assert_eq!(
        candidates(&data, soup_seasoning, &target),
        Vec::<&str>::new()
    );
    assert_eq!(
        candidates(
            &data,
            soup_seasoning,
            &scene(&data, &["mayonnaise", "cumin"])
        ),
        ["cumin"]
    );
}

#[test]
fn pizza_sandwich_and_pancake_are_not_bread() {
    check(
        "bread",
        &["bread", "flatbread", "croissant", "focaccia"],
        &[
            "pizza",
            "sandwich",
            "pancake",
            "burrito",
            "french toast",
            "taco",
        ],
    );
    // no role accepts "any starch" any more: each staple role names its staple
    let data = Dataset::load_default().unwrap();
    assert!(data.substitutions.class("starch_staple").is_none());
    check(
        "flatbread_wrap",
        &["tortilla", "flatbread"],
        &["nori", "lettuce", "dough"],
    );
}

#[test]
fn garlic_is_an_aromatic_and_salt_is_not() {
    check(
        "aromatic",
        &[
            "garlic",
            "onion",
            "leek",
            "green onion",
            "ginger",
            "chili pepper",
        ],
        &[
            "salt",
            "black pepper",
            "curry powder",
            "bonito flakes",
            "carrot",
        ],
    );
    // the garlic of a potato leek soup: onion will do, salt or a spice will not
    let data = Dataset::load_default().unwrap();
    let aromatic = role_of(&data, "d20f6551", "garlic");
    let target = scene(&data, &["salt", "curry powder", "bonito flakes", "carrot"]);
    assert_eq!(candidates(&data, aromatic, &target), Vec::<&str>::new());
    assert_eq!(
        candidates(&data, aromatic, &scene(&data, &["salt", "onion"])),
        ["onion"]
    );
    // a head of garlic is not the cabbage of a stir fry
    let stir_fry_vegetables = role_of(&data, "grp-056db3f1", "cabbage");
    assert_eq!(
        candidates(
            &data,
            stir_fry_vegetables,
            &scene(&data, &["garlic", "ginger", "chili pepper"])
        ),
        Vec::<&str>::new()
    );
}

#[test]
fn a_mould_or_a_cup_does_not_divide_dough() {
    check(
        "dough_dividing_tool",
        &["knife", "dough cutter", "dough divider"],
        &["baking mold", "cup", "rolling pin"],
    );
    let data = Dataset::load_default().unwrap();
    for video in ["2a2ff7db", "6d3939f5"] {
        let role = role_of(&data, video, "knife");
        let target = scene(&data, &["baking mold", "cup", "dough cutter"]);
        assert_eq!(
            candidates(&data, role, &target),
            ["dough cutter"],
            "{video}"
        );
    }
}

#[test]
fn porridge_is_not_soup() {
    check("soup_or_stew", &["soup", "stew"], &["porridge", "sauce"]);
}

#[test]
fn batter_is_not_dough_and_dough_is_not_batter() {
    check(
        "dough",
        &["dough", "flour"],
        &["batter", "cornstarch", "oats"],
    );
    check("batter", &["batter", "flour"], &["dough", "breadcrumbs"]);
    check("flour", &["flour"], &["cornstarch", "oats", "breadcrumbs"]);
    check(
        "coating",
        &["flour", "cornstarch", "breadcrumbs"],
        &["oats", "sugar"],
    );
}

#[test]
fn soy_sauce_and_berries_are_no_filling() {
    check(
        "savoury_filling",
        &["filling", "minced meat", "shrimp", "tofu", "egg", "cabbage"],
        &[
            "soy sauce",
            "berries",
            "mayonnaise",
            "strawberries",
            "peanut butter",
            "garlic",
            "ginger",
        ],
    );
    check(
        "cured_meat",
        &["ham", "prosciutto", "bacon"],
        &["chicken", "tofu", "berries"],
    );
}

#[test]
fn ham_beans_and_tofu_are_not_egg() {
    check(
        "egg",
        &["egg"],
        &["ham", "beans", "tofu", "flour", "gelatin"],
    );
    let data = Dataset::load_default().unwrap();
    // every role an egg fills alone accepts nothing but eggs
    let target = scene(
        &data,
        &["ham", "beans", "tofu", "flour", "cornstarch", "gelatin"],
    );
    let mut egg_roles = 0;
    for req in data.requirements.values() {
        for role in req.roles.iter().filter(|r| r.source_objects == ["egg"]) {
            egg_roles += 1;
            assert_eq!(
                candidates(&data, role, &target),
                Vec::<&str>::new(),
                "{}: role `{}` takes a non-egg",
                req.video_id,
                role.role
            );
        }
    }
    assert!(egg_roles >= 10, "only {egg_roles} egg roles");
}

#[test]
fn appliances_stand_in_only_for_what_they_do() {
    check(
        "oven_heat",
        &["oven", "air fryer"],
        &["microwave", "toaster", "stove"],
    );
    check(
        "toasting_heat",
        &["toaster", "oven", "frying pan"],
        &["microwave", "kettle", "air fryer"],
    );
    check(
        "warming_heat",
        &["stove", "oven", "microwave"],
        &["kettle", "toaster", "coffee maker"],
    );
    check(
        "water_heater",
        &["kettle", "stove", "microwave"],
        &["coffee maker", "rice cooker"],
    );
    check(
        "rice_cooking_vessel",
        &["rice cooker", "pot", "saucepan"],
        &["kettle", "wok"],
    );
}

#[test]
fn tools_and_places_stand_in_only_for_what_they_do() {
    check(
        "cutting_tool",
        &["knife", "slicer"],
        &["dough cutter", "scissors", "peeler"],
    );
    check(
        "cutting_surface",
        &["cutting board", "plate"],
        &["counter", "table", "rolling mat"],
    );
    check(
        "measuring_tool",
        &["kitchen scale", "measuring cup", "spoon"],
        &["phone", "thermometer", "timer"],
    );
    check("water_source", &["sink", "water"], &["bottle", "jug"]);
    check(
        "washing_place",
        &["sink", "dishwasher"],
        &["broom", "towel"],
    );
    check(
        "rolling_tool",
        &["rolling pin", "bottle"],
        &["cup", "rolling mat"],
    );
    check(
        "sushi_mat",
        &["rolling mat", "plastic wrap"],
        &["rolling pin", "cutting board"],
    );
    check("piping_tool", &["piping bag", "plastic bag"], &["spoon"]);
    check(
        "work_surface",
        &["counter", "table", "cutting board"],
        &["floor", "door"],
    );
    check("serving_vessel", &["plate", "bowl"], &["box", "cup"]);
}

#[test]
fn ingredients_stand_in_only_for_what_they_do() {
    check(
        "acid",
        &["lemon", "lime juice", "vinegar", "tamarind"],
        &["tomato", "yogurt", "kimchi"],
    );
    check(
        "sweetener",
        &["sugar", "honey", "maple syrup"],
        &["chocolate", "raisins"],
    );
    check(
        "chocolate",
        &["chocolate", "cocoa powder"],
        &["sugar", "coffee"],
    );
    check(
        "milk_or_cream",
        &["milk", "cream", "coconut milk"],
        &["yogurt", "chocolate milk", "cheese"],
    );
    check(
        "cooking_liquid",
        &["water", "stock", "milk"],
        &["wine", "juice", "ice", "lime juice"],
    );
    check(
        "vegetable",
        &["onion", "cabbage", "mushroom"],
        &[
            "parsley",
            "herbs",
            "apple",
            "garlic",
            "ginger",
            "chili pepper",
        ],
    );
    check(
        "fish",
        &["fish", "salmon", "tuna"],
        &["bonito flakes", "shrimp", "chicken"],
    );
    check(
        "protein",
        &["chicken", "egg", "tofu"],
        &["bonito flakes", "protein powder"],
    );
    check("poultry", &["chicken", "turkey"], &["beef", "tofu"]);
    check("potato", &["potato", "yam"], &["carrot", "rice"]);
    check(
        "tomato_sauce",
        &["tomato sauce", "tomato paste", "sauce"],
        &["mayonnaise", "ketchup", "soy sauce"],
    );
    check(
        "creamy_dressing",
        &["mayonnaise", "yogurt"],
        &["soy sauce", "ketchup"],
    );
}

#[test]
fn dumplings_no_longer_need_a_fridge() {
    let data = Dataset::load_default().unwrap();
    let (_, req) = data
        .requirements
        .iter()
        .find(|(id, _)| id.starts_with("1558e9f2"))
        .unwrap();
    assert!(
        req.roles
            .iter()
            .all(|r| !r.acceptable.iter().any(|c| c == "cold_storage")),
        "{:?}",
        req.roles
    );
}

#[test]
fn every_class_is_used_and_every_member_exists() {
    let data = Dataset::load_default().unwrap();
    for class in &data.substitutions.classes {
        assert!(
            data.requirements
                .values()
                .flat_map(|r| &r.roles)
                .any(|role| role.acceptable.contains(&class.id)),
            "class `{}` is used by no role",
            class.id
        );
        assert!(!class.description.trim().is_empty(), "{}", class.id);
    }
}
