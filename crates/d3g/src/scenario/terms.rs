//! The cost terms an objective entry's `term` names: the one place a TOML term is
//! registered (its name, constructor, fixed-data keys and positive fields).

use super::MIN_POSITIVE;
use crate::cost::{
    Collision, Control, DynTerm, Formation, FormationDistance, Goal, GoalPoint, ObstacleTerm,
    PayloadBalance, PayloadHeight, Speed, VelocityConsensus, Waypoint,
};
use std::sync::Arc;

/// An entry's fixed data (never learned): the keys of [`TermKind::data_keys`].
#[derive(Clone, Debug, Default)]
pub(super) struct TermData {
    /// `reference`: the reference control (empty: zero).
    pub reference: Vec<f64>,
    /// `from_footprint`: add the footprint radii to `radius`.
    pub from_footprint: bool,
    /// `points`: waypoints `(t, q)`.
    pub points: Vec<(usize, [f64; 2])>,
}

/// One term a scenario can name.
pub(super) struct TermKind {
    /// The name `term = "…"` gives; also the term's `DynTerm::name`.
    pub name: &'static str,
    /// Keys of fixed data the entry takes besides the weights and the term's parameters.
    pub data_keys: &'static [&'static str],
    /// The term's parameters whose default lower bound is [`MIN_POSITIVE`] (the weights'
    /// always is); the others are unbounded by default.
    pub positive: &'static [&'static str],
    /// The term with this data.
    pub build: fn(&TermData) -> Arc<dyn DynTerm>,
}

impl TermKind {
    /// The term with no data: its parameter names, defaults and whether it has a terminal
    /// part.
    pub fn prototype(&self) -> Arc<dyn DynTerm> {
        (self.build)(&TermData::default())
    }

    /// Default bounds of the entry's numeric field `field`.
    pub fn default_bounds(&self, field: &str) -> (f64, f64) {
        let positive =
            matches!(field, "weight" | "terminal_weight") || self.positive.contains(&field);
        if positive {
            (MIN_POSITIVE, f64::INFINITY)
        } else {
            (f64::NEG_INFINITY, f64::INFINITY)
        }
    }
}

/// Every term a scenario can name, in the order error messages list them.
pub(super) const TERMS: &[TermKind] = &[
    TermKind {
        name: "goal",
        data_keys: &[],
        positive: &[],
        build: |_| Arc::new(Goal),
    },
    TermKind {
        name: "goal_point",
        data_keys: &[],
        positive: &[],
        build: |_| Arc::new(GoalPoint),
    },
    TermKind {
        name: "control",
        data_keys: &["reference"],
        positive: &[],
        build: |d| {
            Arc::new(Control {
                reference: d.reference.clone(),
            })
        },
    },
    TermKind {
        name: "speed",
        data_keys: &[],
        positive: &[],
        build: |_| Arc::new(Speed),
    },
    TermKind {
        name: "formation",
        data_keys: &[],
        positive: &[],
        build: |_| Arc::new(Formation),
    },
    TermKind {
        name: "formation_distance",
        data_keys: &[],
        positive: &["distance"],
        build: |_| Arc::new(FormationDistance),
    },
    TermKind {
        name: "velocity_consensus",
        data_keys: &[],
        positive: &[],
        build: |_| Arc::new(VelocityConsensus),
    },
    TermKind {
        name: "collision",
        data_keys: &["from_footprint"],
        positive: &["radius"],
        build: |d| {
            Arc::new(Collision {
                from_footprint: d.from_footprint,
            })
        },
    },
    TermKind {
        name: "obstacle",
        data_keys: &[],
        positive: &["radius"],
        build: |_| Arc::new(ObstacleTerm),
    },
    TermKind {
        name: "waypoint",
        data_keys: &["points"],
        positive: &[],
        build: |d| {
            Arc::new(Waypoint {
                points: d.points.clone(),
            })
        },
    },
    TermKind {
        name: "payload_height",
        data_keys: &[],
        positive: &["radius"],
        build: |_| Arc::new(PayloadHeight),
    },
    TermKind {
        name: "payload_balance",
        data_keys: &[],
        positive: &["distance"],
        build: |_| Arc::new(PayloadBalance),
    },
];

/// The names of [`TERMS`], in order.
pub(super) const NAMES: [&str; TERMS.len()] = {
    let mut names = [""; TERMS.len()];
    let mut k = 0;
    while k < TERMS.len() {
        names[k] = TERMS[k].name;
        k += 1;
    }
    names
};

/// The term of this scenario name.
pub(super) fn kind(name: &str) -> Option<&'static TermKind> {
    TERMS.iter().find(|t| t.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_term_is_named_as_it_names_itself_and_its_positive_fields_exist() {
        for t in TERMS {
            let p = t.prototype();
            assert_eq!(p.name(), t.name);
            for f in t.positive {
                assert!(p.param_names().contains(f), "{}: {f}", t.name);
            }
        }
        assert_eq!(super::super::TERM_NAMES, &NAMES[..]);
    }

    #[test]
    fn default_bounds_are_positive_for_weights_radii_and_distances_only() {
        // What the scenario format documents: weights, `radius` and `distance` are positive.
        for t in TERMS {
            for f in ["weight", "terminal_weight"]
                .into_iter()
                .chain(t.prototype().param_names().iter().copied())
            {
                let positive = matches!(f, "weight" | "terminal_weight" | "radius" | "distance");
                assert_eq!(
                    t.default_bounds(f).0 == MIN_POSITIVE,
                    positive,
                    "{}.{f}",
                    t.name
                );
            }
        }
    }
}
