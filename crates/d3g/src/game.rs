//! The dynamic game: robots (model, initial state, parameters θ_i, cost terms), the
//! communication graph, the horizon and the scene.

use crate::cost::{DynTerm, Obstacle};
use crate::error::GameError;
use crate::graph::Graph;
use crate::model::DynModel;
use std::sync::Arc;

/// What a parameter is, whatever it is called and wherever its value was written: a
/// dynamics parameter of the robot's model or a numeric field of one of its cost terms.
/// Games built from the same objective give the same parameter the same id, so learned
/// values can be matched across games by it (see `scenario::transfer`).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum ParamId {
    /// The model's dynamics parameter of this name (`mass`, `accel_gain`).
    Dynamics(String),
    /// A numeric field of a cost term of the robot.
    Term {
        /// The term's name (`goal`, `collision`).
        term: String,
        /// How many terms of that name the robot had before this one (0 unless a robot
        /// carries the same term twice).
        nth: usize,
        /// `weight`, `terminal_weight` or one of the term's `param_names`.
        field: String,
    },
}

impl ParamId {
    /// The display name before disambiguation: `dynamics.mass`, `goal.weight`.
    fn base_name(&self) -> String {
        match self {
            ParamId::Dynamics(name) => format!("dynamics.{name}"),
            ParamId::Term { term, field, .. } => format!("{term}.{field}"),
        }
    }
}

/// Where a parameter's value was read from in a scenario file, as a key path (indices count
/// from 0): what lets the learned values be written back where they belong.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub enum ParamSource {
    /// Not read from a scenario key: built in code, or left to the model's or the term's
    /// default value.
    #[default]
    Default,
    /// A key every robot shares: `objective[0].weight`, `dynamics.mass`,
    /// `dynamics.mass.value`.
    Global(String),
    /// A key of the robot's own table: `robots[2].objective[1].weight`,
    /// `robots[0].dynamics.mass`.
    Robot(String),
}

impl ParamSource {
    /// The key path, unless the value is a default.
    pub fn key(&self) -> Option<&str> {
        match self {
            ParamSource::Default => None,
            ParamSource::Global(k) | ParamSource::Robot(k) => Some(k),
        }
    }
}

/// One numeric parameter of a robot (a weight, a term's number or a dynamics parameter).
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Display name, e.g. `goal.weight`, `collision.radius`, `dynamics.mass` (`goal2.weight`
    /// for a robot's second `goal` term). For tables and files; [`Param::id`] is what the
    /// parameter is.
    pub name: String,
    /// What the parameter is.
    pub id: ParamId,
    /// Where its value was read from (set by the scenario parser).
    pub source: ParamSource,
    /// Current value.
    pub value: f64,
    /// Whether learning may change it.
    pub learnable: bool,
    /// Lower bound of the projection Π.
    pub lower: f64,
    /// Upper bound of the projection Π.
    pub upper: f64,
}

impl Param {
    /// A fixed, unbounded parameter with a default source, named after its id.
    pub fn fixed(id: ParamId, value: f64) -> Self {
        Param {
            name: id.base_name(),
            id,
            source: ParamSource::Default,
            value,
            learnable: false,
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
        }
    }
}

/// A cost term applied to one robot, with indices of its parameters in the robot's θ.
#[derive(Clone)]
pub struct TermInstance {
    /// The feature.
    pub term: Arc<dyn DynTerm>,
    /// Index of the running weight in θ_i.
    pub weight: usize,
    /// Index of the terminal weight in θ_i (may equal `weight`: tied).
    pub terminal_weight: usize,
    /// Indices of the term's own parameters in θ_i, in `param_names` order.
    pub params: Vec<usize>,
}

/// One robot of the game.
#[derive(Clone)]
pub struct Robot {
    /// Dynamics.
    pub model: Arc<dyn DynModel>,
    /// Initial state x_i^0 (data, not an unknown).
    pub x0: Vec<f64>,
    /// Goal position.
    pub goal: [f64; 2],
    /// Formation slot.
    pub slot: [f64; 2],
    /// All numeric parameters θ_i.
    pub params: Vec<Param>,
    /// Indices of the model's dynamics parameters in θ_i.
    pub model_params: Vec<usize>,
    /// Cost terms.
    pub terms: Vec<TermInstance>,
}

impl Robot {
    /// A robot with the model's default dynamics parameters and no cost terms yet.
    pub fn new(model: Arc<dyn DynModel>, x0: Vec<f64>, goal: [f64; 2]) -> Self {
        let names = model.param_names().to_vec();
        let values = model.default_params();
        let params: Vec<Param> = names
            .iter()
            .zip(values)
            .map(|(n, v)| Param::fixed(ParamId::Dynamics(n.to_string()), v))
            .collect();
        let model_params = (0..params.len()).collect();
        Robot {
            model,
            x0,
            goal,
            slot: [0.0, 0.0],
            params,
            model_params,
            terms: Vec::new(),
        }
    }

    /// Adds a term with the given weight (terminal weight tied to it unless given) and the
    /// term's default parameters; returns the term's index.
    pub fn add_term(
        &mut self,
        term: Arc<dyn DynTerm>,
        weight: f64,
        terminal_weight: Option<f64>,
    ) -> usize {
        let name = term.name().to_string();
        let nth = self.terms.iter().filter(|t| t.term.name() == name).count();
        let id = |field: &str| ParamId::Term {
            term: name.clone(),
            nth,
            field: field.to_string(),
        };
        let w = self.push_param(Param::fixed(id("weight"), weight));
        let tw = match terminal_weight {
            Some(v) => self.push_param(Param::fixed(id("terminal_weight"), v)),
            None => w,
        };
        let params = term
            .param_names()
            .iter()
            .zip(term.default_params())
            .map(|(p, v)| self.push_param(Param::fixed(id(p), v)))
            .collect();
        self.terms.push(TermInstance {
            term,
            weight: w,
            terminal_weight: tw,
            params,
        });
        self.terms.len() - 1
    }

    fn push_param(&mut self, mut p: Param) -> usize {
        // Disambiguate repeated term names (two `obstacle` terms, say).
        let base = p.name.clone();
        let mut k = 2;
        while self.params.iter().any(|q| q.name == p.name) {
            let (term, field) = base.split_once('.').unwrap_or((&base, ""));
            p.name = format!("{term}{k}.{field}");
            k += 1;
        }
        self.params.push(p);
        self.params.len() - 1
    }

    /// Index of the parameter with this name.
    pub fn param_index(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    /// Index of the parameter that is `id` (what matching across games should use).
    pub fn param_id_index(&self, id: &ParamId) -> Option<usize> {
        self.params.iter().position(|p| &p.id == id)
    }

    /// Current parameter values θ_i.
    pub fn theta(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.value).collect()
    }

    /// State dimension.
    pub fn n(&self) -> usize {
        self.model.state_names().len()
    }

    /// Control dimension.
    pub fn m(&self) -> usize {
        self.model.control_names().len()
    }

    /// Footprint radius.
    pub fn radius(&self) -> f64 {
        self.model.footprint().radius()
    }
}

/// The game: everything a forward solve needs.
#[derive(Clone)]
pub struct Game {
    /// Horizon T (steps).
    pub horizon: usize,
    /// Step length (s).
    pub dt: f64,
    /// Robots.
    pub robots: Vec<Robot>,
    /// Communication graph (also the cost coupling).
    pub graph: Graph,
    /// Circular obstacles.
    pub obstacles: Vec<Obstacle>,
}

impl Game {
    /// Checks sizes and finiteness of every robot's data.
    pub fn validate(&self) -> Result<(), GameError> {
        if self.horizon == 0 {
            return Err(GameError::Invalid("horizon must be at least 1".into()));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(GameError::Invalid(format!(
                "dt must be positive, got {}",
                self.dt
            )));
        }
        if self.graph.len() != self.robots.len() {
            return Err(GameError::Graph(format!(
                "graph has {} robots, game has {}",
                self.graph.len(),
                self.robots.len()
            )));
        }
        for (i, r) in self.robots.iter().enumerate() {
            let err = |message: String| GameError::Robot { robot: i, message };
            if r.x0.len() != r.n() {
                return Err(err(format!(
                    "x0 has {} entries, model `{}` has {} states",
                    r.x0.len(),
                    r.model.name(),
                    r.n()
                )));
            }
            if r.x0
                .iter()
                .chain(&r.goal)
                .chain(&r.slot)
                .any(|v| !v.is_finite())
            {
                return Err(err("x0, goal and slot must be finite".into()));
            }
            for p in &r.params {
                if !p.value.is_finite() {
                    return Err(err(format!("parameter {} is not finite", p.name)));
                }
                if p.value < p.lower || p.value > p.upper {
                    return Err(err(format!(
                        "parameter {} = {} is outside its bounds [{}, {}]",
                        p.name, p.value, p.lower, p.upper
                    )));
                }
            }
        }
        Ok(())
    }

    /// All robots' parameter vectors Θ = (θ_1..θ_m).
    pub fn thetas(&self) -> Vec<Vec<f64>> {
        self.robots.iter().map(Robot::theta).collect()
    }

    /// Sets all robots' parameter values.
    pub fn set_thetas(&mut self, thetas: &[Vec<f64>]) {
        for (r, th) in self.robots.iter_mut().zip(thetas) {
            for (p, &v) in r.params.iter_mut().zip(th) {
                p.value = v;
            }
        }
    }

    /// Index layout of the unknowns.
    pub fn layout(&self) -> Layout {
        Layout::new(self)
    }
}

/// Where each robot's unknowns `z_i = (x^{1..T}, u^{0..T-1}, λ^{1..T})` sit.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Horizon.
    pub horizon: usize,
    /// State dimension per robot.
    pub n: Vec<usize>,
    /// Control dimension per robot.
    pub m: Vec<usize>,
    /// Offset of z_i in the stacked z.
    pub offset: Vec<usize>,
    /// Total number of unknowns.
    pub total: usize,
}

impl Layout {
    fn new(game: &Game) -> Self {
        let t = game.horizon;
        let n: Vec<usize> = game.robots.iter().map(Robot::n).collect();
        let m: Vec<usize> = game.robots.iter().map(Robot::m).collect();
        let mut offset = Vec::with_capacity(n.len());
        let mut total = 0;
        for i in 0..n.len() {
            offset.push(total);
            total += t * (2 * n[i] + m[i]);
        }
        Layout {
            horizon: t,
            n,
            m,
            offset,
            total,
        }
    }

    /// Size of z_i.
    pub fn size(&self, i: usize) -> usize {
        self.horizon * (2 * self.n[i] + self.m[i])
    }

    /// Offset of x_i^t (t = 1..=T) within z_i.
    pub fn x(&self, i: usize, t: usize) -> usize {
        debug_assert!(t >= 1 && t <= self.horizon);
        (t - 1) * self.n[i]
    }

    /// Offset of u_i^t (t = 0..T-1) within z_i.
    pub fn u(&self, i: usize, t: usize) -> usize {
        self.horizon * self.n[i] + t * self.m[i]
    }

    /// Offset of λ_i^t (t = 1..=T) within z_i.
    pub fn lambda(&self, i: usize, t: usize) -> usize {
        self.horizon * (self.n[i] + self.m[i]) + (t - 1) * self.n[i]
    }

    /// The unknowns of the stacked `z` stage by stage, for the joint LU's column ordering
    /// (position k → unknown): stage t = 0..T−1 holds every robot's `u^t`, then every
    /// robot's `x^{t+1}`, then every robot's `λ^{t+1}`. The KKT rows of a stage touch only
    /// the stages next to it, so the elimination runs forward in time like a Riccati
    /// recursion, in a few large dense blocks; faer's COLAMD ordering of these matrices
    /// leaves many small supernodes and factorises 15–60 % slower (docs/performance.md,
    /// tenth pass).
    pub fn stage_order(&self) -> Vec<usize> {
        let robots = self.n.len();
        let mut order = Vec::with_capacity(self.total);
        for t in 0..self.horizon {
            for i in 0..robots {
                let at = self.offset[i] + self.u(i, t);
                order.extend(at..at + self.m[i]);
            }
            for i in 0..robots {
                let at = self.offset[i] + self.x(i, t + 1);
                order.extend(at..at + self.n[i]);
            }
            for i in 0..robots {
                let at = self.offset[i] + self.lambda(i, t + 1);
                order.extend(at..at + self.n[i]);
            }
        }
        order
    }

    /// Number of state-and-control entries (ξ_i) of robot i: states x^{1..T} then u^{0..T-1}.
    pub fn xi_size(&self, i: usize) -> usize {
        self.horizon * (self.n[i] + self.m[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Graph, GraphKind};
    use crate::model::builtin;

    #[test]
    fn the_stage_order_is_a_permutation_that_goes_stage_by_stage() {
        // Two robots of different sizes (4 and 5 states, 2 controls).
        let robots: Vec<Robot> = ["double_integrator", "unicycle"]
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let model = builtin(m).unwrap();
                let x0 = vec![i as f64; model.state_names().len()];
                Robot::new(model, x0, [0.0, 1.0])
            })
            .collect();
        let game = Game {
            horizon: 4,
            dt: 0.1,
            graph: Graph::build(&GraphKind::Complete, 2, &[[0.0, 0.0], [1.0, 0.0]]).unwrap(),
            robots,
            obstacles: Vec::new(),
        };
        let layout = game.layout();
        let order = layout.stage_order();
        let mut seen = vec![false; layout.total];
        order.iter().for_each(|&j| seen[j] = true);
        assert_eq!(order.len(), layout.total);
        assert!(seen.iter().all(|&s| s));
        // (stage, kind: 0 = u, 1 = x, 2 = λ) of every unknown, in the order's sequence.
        let key = |j: usize| {
            let i = usize::from(j >= layout.offset[1]);
            let k = j - layout.offset[i];
            let (n, m, t) = (layout.n[i], layout.m[i], layout.horizon);
            if k < t * n {
                (k / n, 1)
            } else if k < t * (n + m) {
                ((k - t * n) / m, 0)
            } else {
                ((k - t * (n + m)) / n, 2)
            }
        };
        let keys: Vec<(usize, usize)> = order.iter().map(|&j| key(j)).collect();
        assert!(keys.windows(2).all(|w| w[0] <= w[1]), "{keys:?}");
        assert_eq!(keys[0], (0, 0));
        assert_eq!(*keys.last().unwrap(), (layout.horizon - 1, 2));
    }
}
