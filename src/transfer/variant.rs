//! The paper's five architectures (its ablation), as stage selections over one chain.
//!
//! | variant | stages before Φts | Φts sees |
//! |---|---|---|
//! | `direct` | – | S, G, G_t |
//! | `goal` | Φc | + C |
//! | `goal-rag` | Φc with p_rag | + C |
//! | `property` | Φc, Φp, Φcp, Φtp | + C, P, P_t |
//! | `property-rag` (default) | Φc, Φp with p_rag, Φcp, Φtp | + C, P, P_t |
//!
//! Every variant then decomposes S_t, runs the executor and refines (the same for all).

use super::stages::Stage;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One of the five architectures.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    // S, G, G_t → S_t.
    Direct,
    // Φc → Φts.
    Goal,
    // Φc with retrieval → Φts.
    GoalRag,
    // Φc → Φp → Φcp → Φtp → Φts.
    Property,
    // Φc, Φp with retrieval → Φcp → Φtp → Φts: the paper's full system.
    PropertyRag,
}

impl Variant {
    pub const ALL: [Variant; 5] = [
        Variant::Direct,
        Variant::Goal,
        Variant::GoalRag,
        Variant::Property,
        Variant::PropertyRag,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Direct => "direct",
            Variant::Goal => "goal",
            Variant::GoalRag => "goal-rag",
            Variant::Property => "property",
            Variant::PropertyRag => "property-rag",
        }
    }

    /// True for the variants that predict the core activity C.
    pub fn uses_core_activity(self) -> bool {
        self != Variant::Direct
    }

    /// True for the variants that predict P, P_cp and P_t.
    pub fn uses_property(self) -> bool {
        matches!(self, Variant::Property | Variant::PropertyRag)
    }

    /// True for the variants whose Φc (and Φp) see p_rag.
    pub fn uses_retrieval(self) -> bool {
        matches!(self, Variant::GoalRag | Variant::PropertyRag)
    }

    /// The stages run before Φts, in order.
    pub fn representation_stages(self) -> &'static [Stage] {
        match self {
            Variant::Direct => &[],
            Variant::Goal | Variant::GoalRag => &[Stage::CoreActivity],
            Variant::Property | Variant::PropertyRag => &[
                Stage::CoreActivity,
                Stage::CoreProperty,
                Stage::CommonProperty,
                Stage::TargetProperty,
            ],
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A variant name that is not one of the five.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown variant `{0}`; the variants are direct, goal, goal-rag, property, property-rag")]
pub struct UnknownVariant(pub String);

impl std::str::FromStr for Variant {
    type Err = UnknownVariant;

    fn from_str(name: &str) -> Result<Variant, UnknownVariant> {
        Variant::ALL
            .into_iter()
            .find(|v| v.as_str() == name.trim())
            .ok_or_else(|| UnknownVariant(name.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_five() {
        for v in Variant::ALL {
            assert_eq!(v.as_str().parse::<Variant>(), Ok(v));
            assert_eq!(serde_json::to_value(v).unwrap(), v.as_str());
        }
        let err = "full".parse::<Variant>().unwrap_err().to_string();
        assert!(err.contains("property-rag"), "{err}");
    }
}
