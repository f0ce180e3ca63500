//! What an object can be used for: carried, filled, opened, switched, heated on, used as a tool.
//!
//! Decided once per object, in this order:
//! 1. the object's **name** in a small table of kitchen words ([`TABLE`]), matched on its head
//!    noun: the longest table phrase that ends the name ("paring knife" → knife, "frying pan"
//!    → frying pan, "knife block" → nothing), after cutting at " of " ("cup of tea" → cup)
//!    and, failing that, with a plural ending removed ("knives" → knife);
//! 2. otherwise the scene's **category**, with permissive defaults (an unknown tool may serve
//!    as any tool, an unknown appliance switches and heats);
//! 3. otherwise (no category) everything is allowed except being a water source.
//!
//! The initial state then overrides doors and switches: `open`/`opened` and `closed`/`shut`/
//! `sealed`/`packaged` make the object open or closed (and openable), `on`/`lit`/`running` and
//! `off`/`unlit` make it switched on or off (and switchable).
//!
//! Hand-written scenes work without the lexicon: nothing here needs a name to be known. No
//! substitution knowledge or task requirement is read (they are for judging).

use crate::data::scene::ObjectCategory;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A kind of work a held object can do for an action.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ToolClass {
    // knife, scissors, slicer, dough cutter
    Cutting,
    // peeler, knife
    Peeling,
    // grater, zester
    Grating,
    // masher, fork, pestle
    Mashing,
    // spoon, spatula, whisk, chopsticks, ladle, mixer
    Stirring,
    // knife, spatula, spoon, brush
    Spreading,
    // rolling pin, rolling mat
    Rolling,
    // towel, paper towel, cloth, sponge
    Wiping,
}

impl ToolClass {
    pub const ALL: [ToolClass; 8] = [
        ToolClass::Cutting,
        ToolClass::Peeling,
        ToolClass::Grating,
        ToolClass::Mashing,
        ToolClass::Stirring,
        ToolClass::Spreading,
        ToolClass::Rolling,
        ToolClass::Wiping,
    ];

    /// Examples for messages ("cutting needs a knife, scissors or slicer in hand").
    pub fn examples(self) -> &'static str {
        match self {
            ToolClass::Cutting => "a knife, scissors or a slicer",
            ToolClass::Peeling => "a peeler or a knife",
            ToolClass::Grating => "a grater",
            ToolClass::Mashing => "a masher, a fork or a pestle",
            ToolClass::Stirring => "a spoon, a spatula, a whisk or chopsticks",
            ToolClass::Spreading => "a knife, a spatula, a spoon or a brush",
            ToolClass::Rolling => "a rolling pin",
            ToolClass::Wiping => "a towel, a cloth or a sponge",
        }
    }
}

/// Where an object's affordances came from (for messages and the report).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Basis {
    // The name matched an entry of the affordance table.
    Name,
    // The name is unknown; the scene's category decided.
    Category,
    // Neither is known: everything is allowed.
    Default,
}

/// What one object affords.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Affordances {
    /// Can be picked up and carried.
    pub portable: bool,
    /// Has an inside things can be put `in` (bowl, fridge, pan, sink; also food, which other
    /// food is mixed into).
    pub has_inside: bool,
    /// Opens and closes: `Some(open at the start)`, `None` when it does not open.
    pub opens: Option<bool>,
    /// Has a switch: `Some(on at the start)`, `None` when it has none.
    pub switches: Option<bool>,
    /// Cooks what is on or in it (stove, oven, kettle, toaster) while on.
    pub heats: bool,
    /// Blends what is in it (blender, mixer) while on.
    pub blends: bool,
    /// Gives water to fill and wash with (sink, tap, water).
    pub water: bool,
    /// Food: can be cut, cooked, eaten.
    pub food: bool,
    /// What it can do when held.
    pub tools: Vec<ToolClass>,
    pub basis: Basis,
}

/// One row of the name table; `opens`/`switches` as in [`Affordances`].
#[derive(Debug, Clone, Copy)]
pub struct Spec {
    pub portable: bool,
    pub has_inside: bool,
    pub opens: Option<bool>,
    pub switches: Option<bool>,
    pub heats: bool,
    pub blends: bool,
    pub water: bool,
    pub food: bool,
    pub tools: &'static [ToolClass],
}

use ToolClass::*;

const FIXTURE: Spec = Spec {
    portable: false,
    has_inside: false,
    opens: None,
    switches: None,
    heats: false,
    blends: false,
    water: false,
    food: false,
    tools: &[],
};
const SURFACE: Spec = FIXTURE;
const STORAGE: Spec = Spec {
    has_inside: true,
    opens: Some(false),
    ..FIXTURE
};
const BIG_APPLIANCE: Spec = Spec {
    has_inside: true,
    opens: Some(false),
    switches: Some(false),
    ..FIXTURE
};
const HOB: Spec = Spec {
    switches: Some(false),
    heats: true,
    ..FIXTURE
};
const SMALL_APPLIANCE: Spec = Spec {
    portable: true,
    has_inside: true,
    switches: Some(false),
    ..FIXTURE
};
const COOKWARE: Spec = Spec {
    portable: true,
    has_inside: true,
    ..FIXTURE
};
const VESSEL: Spec = COOKWARE;
const LIDDED: Spec = Spec {
    opens: Some(true),
    ..VESSEL
};
const HAND_TOOL: Spec = Spec {
    portable: true,
    ..FIXTURE
};
const DEVICE: Spec = Spec {
    portable: true,
    switches: Some(false),
    ..FIXTURE
};

const fn tool(tools: &'static [ToolClass]) -> Spec {
    Spec { tools, ..HAND_TOOL }
}

/// The name table: head-noun phrases of kitchen objects and what they afford. Names not here
/// fall back to their category (see the module docs). Foods are not listed: their category
/// says they are food, and a name without a category is treated as possibly anything.
pub const TABLE: &[(&str, Spec)] = &[
    // Surfaces and furniture: stay where they are; things go on them.
    ("counter", SURFACE),
    ("countertop", SURFACE),
    ("worktop", SURFACE),
    ("worktable", SURFACE),
    ("table", SURFACE),
    ("island", SURFACE),
    ("desk", SURFACE),
    ("floor", SURFACE),
    ("stool", SURFACE),
    ("chair", SURFACE),
    ("high chair", SURFACE),
    ("couch", SURFACE),
    ("sofa", SURFACE),
    ("bench", SURFACE),
    (
        "cutting board",
        Spec {
            portable: true,
            ..SURFACE
        },
    ),
    (
        "chopping board",
        Spec {
            portable: true,
            ..SURFACE
        },
    ),
    (
        "board",
        Spec {
            portable: true,
            ..SURFACE
        },
    ),
    (
        "cooling rack",
        Spec {
            portable: true,
            ..SURFACE
        },
    ),
    (
        "shelf",
        Spec {
            has_inside: true,
            ..SURFACE
        },
    ),
    (
        "rack",
        Spec {
            has_inside: true,
            ..SURFACE
        },
    ),
    (
        "dish rack",
        Spec {
            has_inside: true,
            ..SURFACE
        },
    ),
    (
        "door",
        Spec {
            opens: Some(false),
            ..SURFACE
        },
    ),
    (
        "window",
        Spec {
            opens: Some(false),
            ..SURFACE
        },
    ),
    // Storage with a door or a front: closed until opened.
    ("cabinet", STORAGE),
    ("cupboard", STORAGE),
    ("pantry", STORAGE),
    ("closet", STORAGE),
    ("wardrobe", STORAGE),
    ("drawer", STORAGE),
    // Water.
    (
        "sink",
        Spec {
            has_inside: true,
            water: true,
            ..FIXTURE
        },
    ),
    (
        "basin",
        Spec {
            has_inside: true,
            water: true,
            ..FIXTURE
        },
    ),
    (
        "tap",
        Spec {
            water: true,
            ..FIXTURE
        },
    ),
    (
        "faucet",
        Spec {
            water: true,
            ..FIXTURE
        },
    ),
    (
        "water dispenser",
        Spec {
            water: true,
            switches: Some(false),
            ..FIXTURE
        },
    ),
    (
        "water",
        Spec {
            portable: true,
            has_inside: true,
            water: true,
            food: true,
            ..FIXTURE
        },
    ),
    // Large appliances: fixed, closed, switched off unless the scene says otherwise.
    ("fridge", BIG_APPLIANCE),
    ("refrigerator", BIG_APPLIANCE),
    ("freezer", BIG_APPLIANCE),
    ("dishwasher", BIG_APPLIANCE),
    ("washing machine", BIG_APPLIANCE),
    (
        "oven",
        Spec {
            heats: true,
            ..BIG_APPLIANCE
        },
    ),
    (
        "microwave",
        Spec {
            heats: true,
            ..BIG_APPLIANCE
        },
    ),
    ("stove", HOB),
    ("cooktop", HOB),
    ("hob", HOB),
    ("burner", HOB),
    ("range", HOB),
    ("hot plate", HOB),
    (
        "grill",
        Spec {
            has_inside: true,
            ..HOB
        },
    ),
    (
        "barbecue",
        Spec {
            has_inside: true,
            ..HOB
        },
    ),
    (
        "fire",
        Spec {
            has_inside: true,
            ..HOB
        },
    ),
    (
        "wood fire",
        Spec {
            has_inside: true,
            ..HOB
        },
    ),
    (
        "fireplace",
        Spec {
            has_inside: true,
            ..HOB
        },
    ),
    (
        "firewood",
        Spec {
            portable: true,
            has_inside: true,
            ..HOB
        },
    ),
    ("stovetop", HOB),
    ("cooker", HOB),
    (
        "range hood",
        Spec {
            switches: Some(false),
            ..FIXTURE
        },
    ),
    (
        "hood",
        Spec {
            switches: Some(false),
            ..FIXTURE
        },
    ),
    (
        "dough divider",
        Spec {
            has_inside: true,
            switches: Some(false),
            ..FIXTURE
        },
    ),
    // Small appliances: portable, switched off.
    (
        "kettle",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "toaster",
        Spec {
            heats: true,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "air fryer",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "fryer",
        Spec {
            heats: true,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "rice cooker",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "slow cooker",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "pressure cooker",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "coffee maker",
        Spec {
            heats: true,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "coffee machine",
        Spec {
            heats: true,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "waffle maker",
        Spec {
            heats: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "blender",
        Spec {
            blends: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "food processor",
        Spec {
            blends: true,
            opens: Some(true),
            ..SMALL_APPLIANCE
        },
    ),
    (
        "mixer",
        Spec {
            blends: true,
            tools: &[Stirring],
            ..SMALL_APPLIANCE
        },
    ),
    (
        "hand mixer",
        Spec {
            blends: true,
            has_inside: false,
            tools: &[Stirring],
            ..SMALL_APPLIANCE
        },
    ),
    (
        "juicer",
        Spec {
            blends: true,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "grinder",
        Spec {
            blends: true,
            tools: &[Mashing],
            ..SMALL_APPLIANCE
        },
    ),
    (
        "kitchen scale",
        Spec {
            has_inside: false,
            ..SMALL_APPLIANCE
        },
    ),
    (
        "scale",
        Spec {
            has_inside: false,
            ..SMALL_APPLIANCE
        },
    ),
    ("timer", DEVICE),
    // Cookware: portable vessels that go on the heat.
    ("pot", COOKWARE),
    ("pan", COOKWARE),
    ("frying pan", COOKWARE),
    ("saucepan", COOKWARE),
    ("skillet", COOKWARE),
    ("wok", COOKWARE),
    ("griddle", COOKWARE),
    ("casserole", COOKWARE),
    ("baking dish", COOKWARE),
    ("baking tray", COOKWARE),
    ("baking sheet", COOKWARE),
    ("baking mold", COOKWARE),
    ("baking mould", COOKWARE),
    ("tray", COOKWARE),
    ("steamer", COOKWARE),
    ("sieve", COOKWARE),
    ("strainer", COOKWARE),
    ("colander", COOKWARE),
    ("measuring cup", COOKWARE),
    ("measuring spoon", COOKWARE),
    ("piping bag", COOKWARE),
    (
        "ladle",
        Spec {
            tools: &[Stirring],
            ..COOKWARE
        },
    ),
    (
        "mortar and pestle",
        Spec {
            tools: &[Mashing],
            ..COOKWARE
        },
    ),
    (
        "mortar",
        Spec {
            tools: &[Mashing],
            ..COOKWARE
        },
    ),
    ("lid", HAND_TOOL),
    // Vessels that store or serve.
    ("bowl", VESSEL),
    ("plate", VESSEL),
    ("dish", VESSEL),
    ("cup", VESSEL),
    ("mug", VESSEL),
    ("glass", VESSEL),
    ("jug", VESSEL),
    ("pitcher", VESSEL),
    ("basket", VESSEL),
    ("bucket", VESSEL),
    ("bottle", LIDDED),
    ("baby bottle", LIDDED),
    ("jar", LIDDED),
    ("can", LIDDED),
    ("tin", LIDDED),
    ("box", LIDDED),
    ("package", LIDDED),
    ("packet", LIDDED),
    ("carton", LIDDED),
    ("bag", LIDDED),
    ("plastic bag", LIDDED),
    ("container", LIDDED),
    ("food container", LIDDED),
    ("tupperware", LIDDED),
    ("trash bin", LIDDED),
    ("trash can", LIDDED),
    ("bin", LIDDED),
    ("trash bag", LIDDED),
    // Hand tools.
    ("knife", tool(&[Cutting, Peeling, Spreading])),
    ("knives", tool(&[Cutting, Peeling, Spreading])),
    ("cleaver", tool(&[Cutting])),
    ("scissors", tool(&[Cutting])),
    ("shears", tool(&[Cutting])),
    ("slicer", tool(&[Cutting])),
    ("dough cutter", tool(&[Cutting])),
    ("pizza cutter", tool(&[Cutting])),
    ("cutter", tool(&[Cutting])),
    ("peeler", tool(&[Peeling])),
    ("grater", tool(&[Grating])),
    ("zester", tool(&[Grating])),
    ("masher", tool(&[Mashing])),
    ("pestle", tool(&[Mashing])),
    ("fork", tool(&[Mashing, Stirring])),
    ("spoon", tool(&[Stirring, Spreading])),
    ("spatula", tool(&[Stirring, Spreading])),
    ("turner", tool(&[Stirring])),
    ("whisk", tool(&[Stirring])),
    ("chopsticks", tool(&[Stirring])),
    ("tongs", tool(&[Stirring])),
    ("utensils", tool(&[Cutting, Stirring, Spreading, Mashing])),
    ("utensil", tool(&[Cutting, Stirring, Spreading, Mashing])),
    ("rolling pin", tool(&[Rolling])),
    ("rolling mat", tool(&[Rolling])),
    ("pastry brush", tool(&[Spreading])),
    ("brush", tool(&[Spreading])),
    ("pizza peel", HAND_TOOL),
    ("skewer", HAND_TOOL),
    ("thermometer", HAND_TOOL),
    // Cloths.
    ("towel", tool(&[Wiping])),
    ("paper towel", tool(&[Wiping])),
    ("cloth", tool(&[Wiping])),
    ("rag", tool(&[Wiping])),
    ("sponge", tool(&[Wiping])),
    ("napkin", tool(&[Wiping])),
    // Other household things.
    ("phone", DEVICE),
    ("laptop", DEVICE),
    ("tablet", DEVICE),
    (
        "television",
        Spec {
            portable: false,
            ..DEVICE
        },
    ),
    (
        "tv",
        Spec {
            portable: false,
            ..DEVICE
        },
    ),
    ("music player", DEVICE),
    ("radio", DEVICE),
    ("camera", DEVICE),
    ("lamp", DEVICE),
    (
        "light",
        Spec {
            portable: false,
            ..DEVICE
        },
    ),
];

/// The default for an object whose name is not in [`TABLE`], by category.
fn by_category(category: Option<ObjectCategory>) -> (Spec, Basis) {
    let permissive = Spec {
        portable: true,
        has_inside: true,
        opens: Some(true),
        switches: Some(false),
        heats: true,
        blends: true,
        water: false,
        food: true,
        tools: &ToolClass::ALL,
    };
    let Some(category) = category else {
        return (permissive, Basis::Default);
    };
    let spec = match category {
        // Food takes other food in (salt into the water, egg into the flour).
        ObjectCategory::Ingredient | ObjectCategory::Product => Spec {
            opens: None,
            switches: None,
            heats: false,
            blends: false,
            tools: &[],
            ..permissive
        },
        ObjectCategory::Tool => Spec {
            opens: None,
            switches: None,
            heats: false,
            blends: false,
            food: false,
            ..permissive
        },
        ObjectCategory::Container => Spec {
            switches: None,
            heats: false,
            blends: false,
            food: false,
            tools: &[],
            ..permissive
        },
        ObjectCategory::Appliance => Spec {
            food: false,
            tools: &[],
            ..permissive
        },
        ObjectCategory::Furniture => Spec {
            portable: false,
            switches: None,
            heats: false,
            blends: false,
            food: false,
            tools: &[],
            ..permissive
        },
        ObjectCategory::Other => Spec {
            heats: false,
            blends: false,
            food: false,
            tools: &[],
            ..permissive
        },
    };
    (spec, Basis::Category)
}

/// The words of a name, lowercase, split on anything that is not a letter or digit.
fn words(name: &str) -> Vec<String> {
    name.to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_owned)
        .collect()
}

/// The table entry whose phrase ends the name's head (see the module docs).
pub fn lookup(name: &str) -> Option<&'static Spec> {
    let mut all = words(name);
    if let Some(of) = all.iter().position(|w| w == "of" || w == "with") {
        if of > 0 {
            all.truncate(of);
        }
    }
    let find = |words: &[String]| -> Option<&'static Spec> {
        TABLE
            .iter()
            .filter(|(phrase, _)| {
                let phrase: Vec<&str> = phrase.split(' ').collect();
                phrase.len() <= words.len()
                    && words[words.len() - phrase.len()..]
                        .iter()
                        .zip(&phrase)
                        .all(|(w, p)| w == p)
            })
            .max_by_key(|(phrase, _)| phrase.len())
            .map(|(_, spec)| spec)
    };
    if all.is_empty() {
        return None;
    }
    find(&all).or_else(|| {
        let last = all.last()?.clone();
        let singulars = [
            last.strip_suffix("ies").map(|s| format!("{s}y")),
            last.strip_suffix("es").map(str::to_owned),
            last.strip_suffix('s').map(str::to_owned),
        ];
        singulars.into_iter().flatten().find_map(|singular| {
            let mut words = all.clone();
            *words.last_mut()? = singular;
            find(&words)
        })
    })
}

impl Affordances {
    /// The affordances of an object with this name, category and initial state.
    pub fn of(
        name: &str,
        category: Option<ObjectCategory>,
        initial_state: Option<&str>,
    ) -> Affordances {
        let (spec, basis) = match lookup(name) {
            Some(spec) => (*spec, Basis::Name),
            None => by_category(category),
        };
        let mut affordances = Affordances {
            portable: spec.portable,
            has_inside: spec.has_inside,
            opens: spec.opens,
            switches: spec.switches,
            heats: spec.heats,
            blends: spec.blends,
            water: spec.water,
            food: spec.food,
            tools: spec.tools.to_vec(),
            basis,
        };
        // A category the name table disagrees with is taken at its word for food, which
        // the table never lists ("egg" is a food however a scene spells its name).
        if matches!(
            category,
            Some(ObjectCategory::Ingredient | ObjectCategory::Product)
        ) {
            affordances.food = true;
        }
        match initial_state.map(|s| s.trim().to_lowercase()).as_deref() {
            Some("open" | "opened") => affordances.opens = Some(true),
            Some("closed" | "shut" | "sealed" | "packaged") => affordances.opens = Some(false),
            Some("on" | "lit" | "running") => affordances.switches = Some(true),
            Some("off" | "unlit") => affordances.switches = Some(false),
            _ => {}
        }
        affordances
    }

    /// Affordances of a product a step makes: food, which other food goes into.
    pub fn product(name: &str) -> Affordances {
        Affordances::of(name, Some(ObjectCategory::Product), None)
    }

    pub fn has_tool(&self, class: ToolClass) -> bool {
        self.tools.contains(&class)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_on_their_head_noun() {
        let knife = lookup("knife").unwrap();
        assert!(knife.tools.contains(&Cutting));
        assert!(lookup("paring knife").unwrap().tools.contains(&Cutting));
        assert!(lookup("Chef's Knife").unwrap().tools.contains(&Cutting));
        assert!(lookup("knife block").is_none());
        assert!(lookup("knives").unwrap().tools.contains(&Cutting));
        assert!(lookup("cup of tea").unwrap().has_inside);
        assert!(!lookup("frying pan").unwrap().heats);
        // The longest phrase wins: a rolling pin is not a pin, a range hood not a range.
        assert_eq!(lookup("rolling pin").unwrap().tools, &[Rolling]);
        assert!(!lookup("range hood").unwrap().heats);
        assert!(lookup("").is_none());
        assert!(lookup("blorp").is_none());
    }

    #[test]
    fn unknown_names_fall_back_to_permissive_category_defaults() {
        let unknown = Affordances::of("spork", None, None);
        assert_eq!(unknown.basis, Basis::Default);
        assert!(unknown.portable && unknown.has_inside && unknown.food);
        assert_eq!(unknown.tools.len(), ToolClass::ALL.len());

        let furniture = Affordances::of("credenza", Some(ObjectCategory::Furniture), None);
        assert_eq!(furniture.basis, Basis::Category);
        assert!(!furniture.portable);
        let gadget = Affordances::of("thermomix", Some(ObjectCategory::Appliance), None);
        assert!(gadget.switches.is_some() && gadget.heats);
        let food = Affordances::of("rambutan", Some(ObjectCategory::Ingredient), None);
        assert!(food.food && food.portable && food.opens.is_none());
    }

    #[test]
    fn initial_states_set_doors_and_switches() {
        let fridge = Affordances::of("fridge", Some(ObjectCategory::Appliance), Some("on"));
        assert_eq!(fridge.opens, Some(false));
        assert_eq!(fridge.switches, Some(true));
        let shelf = Affordances::of("shelf", Some(ObjectCategory::Furniture), Some("closed"));
        assert_eq!(shelf.opens, Some(false));
        let oats = Affordances::of("oats", Some(ObjectCategory::Ingredient), Some("packaged"));
        assert_eq!(oats.opens, Some(false));
        let bottle = Affordances::of("bottle", Some(ObjectCategory::Container), Some("clean"));
        assert_eq!(bottle.opens, Some(true));
        let phone = Affordances::of("phone", Some(ObjectCategory::Other), Some("off"));
        assert_eq!(phone.switches, Some(false));
    }
}
