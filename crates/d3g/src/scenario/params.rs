//! Parameters as scenario files set them: `[dynamics]` entries and objective entries, with
//! their learnable flags, initial guesses and bounds, and the key paths that set them.

use super::values::{
    as_array, as_bool, as_bound, as_f64, as_numbers, as_str, as_table, as_usize, as_vec2, index,
    join, num, wrong_type, Ctx, Res, Tab,
};
use super::{list_or_none, MIN_POSITIVE, TERM_NAMES};
use crate::cost::{
    Collision, Control, DynTerm, Formation, FormationDistance, Goal, ObstacleTerm, PayloadBalance,
    PayloadHeight, Speed, VelocityConsensus, Waypoint,
};
use crate::game::Robot;
use crate::model::DynModel;
use std::collections::BTreeMap;
use std::sync::Arc;
use toml::Value;

const PARAM_KEYS: &[&str] = &["value", "learn", "init", "lower", "upper"];

const ENTRY_KEYS: &[&str] = &[
    "term",
    "weight",
    "terminal_weight",
    "learn",
    "init",
    "lower",
    "upper",
];

// Parameters: value, learnable flag, initial guess and bounds, with the keys that set them.

/// One numeric parameter as the scenario sets it.
#[derive(Clone, Debug)]
pub(super) struct ParamSpec {
    pub value: f64,
    value_key: String,
    learn: bool,
    init: Option<(f64, String)>,
    lower: f64,
    upper: f64,
    upper_key: String,
}

impl ParamSpec {
    pub(super) fn check(&self, ctx: &Ctx, what: &str) -> Res<()> {
        if self.lower > self.upper {
            return ctx.err(
                &self.upper_key,
                format!(
                    "upper bound {} of {what} is below its lower bound {}; expected lower ≤ upper",
                    num(self.upper),
                    num(self.lower)
                ),
            );
        }
        let within = |v: f64| v >= self.lower && v <= self.upper;
        if !within(self.value) {
            return ctx.err(
                &self.value_key,
                format!(
                    "{what} = {} is outside its bounds [{}, {}]; expected a value within them \
                     (set `lower`/`upper` to change the bounds)",
                    num(self.value),
                    num(self.lower),
                    num(self.upper)
                ),
            );
        }
        if let Some((v, key)) = &self.init {
            if !self.learn {
                return ctx.err(
                    key,
                    format!("an initial guess is given for {what}, which is not learned; add it to `learn`"),
                );
            }
            if !within(*v) {
                return ctx.err(
                    key,
                    format!(
                        "initial guess {} of {what} is outside its bounds [{}, {}]",
                        num(*v),
                        num(self.lower),
                        num(self.upper)
                    ),
                );
            }
        }
        Ok(())
    }

    /// Writes the spec into parameter `k` of `robot`; records the initial guess.
    pub(super) fn apply(&self, robot: &mut Robot, k: usize, inits: &mut Vec<(usize, f64)>) {
        let p = &mut robot.params[k];
        p.value = self.value;
        p.learnable = self.learn;
        p.lower = self.lower;
        p.upper = self.upper;
        if let Some((v, _)) = self.init {
            inits.push((k, v));
        }
    }
}

// ---------------------------------------------------------------------------------------
// Dynamics parameters: `[dynamics]` and `robots[i].dynamics`.

/// What one `[dynamics]` entry sets (fields left `None` are inherited or defaulted).
#[derive(Clone, Debug, Default)]
pub(super) struct DynPartial {
    pub key: String,
    value: Option<(f64, String)>,
    learn: Option<bool>,
    init: Option<(f64, String)>,
    lower: Option<f64>,
    upper: Option<(f64, String)>,
}

impl DynPartial {
    /// Nothing set yet, at key path `key`.
    pub(super) fn at(key: String) -> Self {
        DynPartial {
            key,
            ..Default::default()
        }
    }

    /// Fields of `over` replace those of `self`.
    pub(super) fn merged(&self, over: &DynPartial) -> DynPartial {
        DynPartial {
            key: over.key.clone(),
            value: over.value.clone().or_else(|| self.value.clone()),
            learn: over.learn.or(self.learn),
            init: over.init.clone().or_else(|| self.init.clone()),
            lower: over.lower.or(self.lower),
            upper: over.upper.clone().or_else(|| self.upper.clone()),
        }
    }

    /// The parameter: unset fields take the model's default value, bounds
    /// `[MIN_POSITIVE, inf)` and `learn = false`.
    pub(super) fn finish(&self, default: f64) -> ParamSpec {
        let (value, value_key) = match &self.value {
            Some((v, k)) => (*v, k.clone()),
            None => (default, self.key.clone()),
        };
        let (upper, upper_key) = match &self.upper {
            Some((v, k)) => (*v, k.clone()),
            None => (f64::INFINITY, join(&self.key, "upper")),
        };
        ParamSpec {
            value,
            value_key,
            learn: self.learn.unwrap_or(false),
            init: self.init.clone(),
            lower: self.lower.unwrap_or(MIN_POSITIVE),
            upper,
            upper_key,
        }
    }
}

/// Parses a `dynamics` table. With `model`, every name must be one of its parameters.
pub(super) fn parse_dynamics(
    ctx: &Ctx,
    path: &str,
    v: &Value,
    model: Option<&dyn DynModel>,
) -> Res<BTreeMap<String, DynPartial>> {
    let t = as_table(ctx, path, v, "a table of dynamics parameters")?;
    let mut out = BTreeMap::new();
    for (pname, pv) in t {
        let key = join(path, pname);
        if let Some(m) = model {
            if !m.param_names().contains(&pname.as_str()) {
                return ctx.err(
                    &key,
                    format!(
                        "model `{}` has no dynamics parameter `{pname}`; its parameters: {}",
                        m.name(),
                        list_or_none(m.param_names())
                    ),
                );
            }
        }
        let mut d = DynPartial {
            key: key.clone(),
            ..Default::default()
        };
        match pv {
            Value::Table(pt) => {
                let tab = Tab {
                    ctx,
                    path: &key,
                    table: pt,
                };
                tab.check_keys(PARAM_KEYS, " in a dynamics parameter")?;
                d.value = tab.opt("value", as_f64)?.map(|x| (x, tab.key("value")));
                d.learn = tab.opt("learn", as_bool)?;
                d.init = tab.opt("init", as_f64)?.map(|x| (x, tab.key("init")));
                d.lower = tab.opt("lower", |c, k, v| as_bound(c, k, v, true))?;
                d.upper = tab
                    .opt("upper", |c, k, v| as_bound(c, k, v, false))?
                    .map(|x| (x, tab.key("upper")));
            }
            Value::Integer(_) | Value::Float(_) => {
                d.value = Some((as_f64(ctx, &key, pv)?, key.clone()));
            }
            _ => {
                return wrong_type(
                    ctx,
                    &key,
                    "a number or a table { value, learn, init, lower, upper }",
                    pv,
                )
            }
        }
        out.insert(pname.clone(), d);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Objective entries.

/// One parsed `[[objective]]` (or `[[robots.objective]]`) entry, robot-independent.
#[derive(Clone, Debug)]
pub(super) struct TermSpec {
    pub path: String,
    pub term: String,
    /// `weight`, then `terminal_weight` if given, then the term's parameters in
    /// `param_names` order.
    pub fields: Vec<(String, ParamSpec)>,
    pub has_terminal_weight: bool,
    reference: Option<Vec<f64>>,
    from_footprint: bool,
    points: Vec<(usize, [f64; 2])>,
}

impl TermSpec {
    pub(super) fn field(&self, name: &str) -> Option<&ParamSpec> {
        self.fields.iter().find(|(n, _)| n == name).map(|(_, s)| s)
    }

    /// The cost term for robot `i` (checks `reference` against its control dimension).
    pub(super) fn instantiate(
        &self,
        ctx: &Ctx,
        i: usize,
        model: &dyn DynModel,
    ) -> Res<Arc<dyn DynTerm>> {
        if let Some(r) = &self.reference {
            let m = model.control_names();
            if r.len() != m.len() {
                return ctx.err(
                    &join(&self.path, "reference"),
                    format!(
                        "expected an array of {} numbers (robot {i}'s model `{}` has controls {}), got {}",
                        m.len(),
                        model.name(),
                        m.join(", "),
                        r.len()
                    ),
                );
            }
        }
        Ok(prototype(
            &self.term,
            self.reference.clone().unwrap_or_default(),
            self.from_footprint,
            self.points.clone(),
        ))
    }
}

/// A cost term by scenario name (callers check the name first).
fn prototype(
    term: &str,
    reference: Vec<f64>,
    from_footprint: bool,
    points: Vec<(usize, [f64; 2])>,
) -> Arc<dyn DynTerm> {
    match term {
        "goal" => Arc::new(Goal),
        "control" => Arc::new(Control { reference }),
        "speed" => Arc::new(Speed),
        "formation" => Arc::new(Formation),
        "formation_distance" => Arc::new(FormationDistance),
        "velocity_consensus" => Arc::new(VelocityConsensus),
        "collision" => Arc::new(Collision { from_footprint }),
        "obstacle" => Arc::new(ObstacleTerm),
        "payload_height" => Arc::new(PayloadHeight),
        "payload_balance" => Arc::new(PayloadBalance),
        _ => Arc::new(Waypoint { points }),
    }
}

/// Keys a term takes besides [`ENTRY_KEYS`] and its parameters: fixed data.
fn data_keys(term: &str) -> &'static [&'static str] {
    match term {
        "control" => &["reference"],
        "collision" => &["from_footprint"],
        "waypoint" => &["points"],
        _ => &[],
    }
}

/// Default bounds of a term's parameter.
fn default_bounds(field: &str) -> (f64, f64) {
    match field {
        "weight" | "terminal_weight" | "radius" | "distance" => (MIN_POSITIVE, f64::INFINITY),
        _ => (f64::NEG_INFINITY, f64::INFINITY),
    }
}

/// Parses an optional array of objective entries at `path`; refuses a term given twice.
pub(super) fn parse_objective_list(
    ctx: &Ctx,
    path: &str,
    v: Option<&Value>,
    horizon: usize,
) -> Res<Vec<TermSpec>> {
    let Some(v) = v else {
        return Ok(Vec::new());
    };
    let what = if path == "objective" {
        "an array of tables ([[objective]] entries)"
    } else {
        "an array of tables ([[robots.objective]] entries)"
    };
    let list = as_array(ctx, path, v, what)?;
    let mut out: Vec<TermSpec> = Vec::with_capacity(list.len());
    for (k, e) in list.iter().enumerate() {
        let spec = parse_entry(ctx, &index(path, k), e, horizon)?;
        if let Some(prev) = out.iter().find(|s| s.term == spec.term) {
            return ctx.err(
                &join(&spec.path, "term"),
                format!(
                    "term `{}` is already given at {}; expected each term at most once per list",
                    spec.term, prev.path
                ),
            );
        }
        out.push(spec);
    }
    Ok(out)
}

fn parse_entry(ctx: &Ctx, path: &str, v: &Value, horizon: usize) -> Res<TermSpec> {
    let table = as_table(ctx, path, v, "a table (an objective entry)")?;
    let tab = Tab { ctx, path, table };
    let term = tab.need("term", "a term name", as_str)?.to_string();
    if !TERM_NAMES.contains(&term.as_str()) {
        return ctx.err(
            &tab.key("term"),
            format!(
                "unknown term `{term}`; expected one of: {}",
                TERM_NAMES.join(", ")
            ),
        );
    }
    let proto = prototype(&term, Vec::new(), false, Vec::new());
    let param_names = proto.param_names().to_vec();
    let defaults = proto.default_params();
    let mut allowed: Vec<&str> = ENTRY_KEYS.to_vec();
    allowed.extend(param_names.iter().copied());
    allowed.extend(data_keys(&term).iter().copied());
    tab.check_keys(&allowed, &format!(" for term `{term}`"))?;

    // Values.
    let weight = tab.need("weight", "a number (the term's weight)", as_f64)?;
    let terminal_weight = tab.opt("terminal_weight", as_f64)?;
    if terminal_weight.is_some() && !proto.has_terminal() {
        return ctx.err(
            &tab.key("terminal_weight"),
            format!(
                "term `{term}` has no terminal cost (running steps only); remove terminal_weight"
            ),
        );
    }
    let mut names: Vec<String> = vec!["weight".into()];
    let mut vals = vec![weight];
    if let Some(tw) = terminal_weight {
        names.push("terminal_weight".into());
        vals.push(tw);
    }
    for (p, d) in param_names.iter().zip(&defaults) {
        names.push(p.to_string());
        vals.push(tab.opt(p, as_f64)?.unwrap_or(*d));
    }
    let weight_fields: Vec<&str> = names
        .iter()
        .take(1 + usize::from(terminal_weight.is_some()))
        .map(String::as_str)
        .collect();
    let field_list = names.join(", ");
    let check_field = |key: &str, f: &str| -> Res<()> {
        if names.iter().any(|n| n == f) {
            Ok(())
        } else if f == "terminal_weight" {
            ctx.err(
                key,
                "terminal_weight is tied to weight (the same parameter); give `terminal_weight` \
                 to set it separately",
            )
        } else {
            ctx.err(
                key,
                format!(
                    "`{f}` is not a numeric field of term `{term}`; expected one of: {field_list}"
                ),
            )
        }
    };

    // learn
    let mut learn: Vec<String> = Vec::new();
    if let Some(lv) = tab.get("learn") {
        let key = tab.key("learn");
        match lv {
            Value::Boolean(true) => learn.extend(weight_fields.iter().map(|s| s.to_string())),
            Value::Boolean(false) => {}
            Value::Array(a) => {
                for (k, f) in a.iter().enumerate() {
                    let fk = index(&key, k);
                    let f = as_str(ctx, &fk, f)?;
                    check_field(&fk, f)?;
                    learn.push(f.to_string());
                }
            }
            _ => {
                return wrong_type(
                    ctx,
                    &key,
                    &format!("true, false or a list of field names (of: {field_list})"),
                    lv,
                )
            }
        }
    }

    // init, lower, upper: a number (for the weights) or a table per field.
    let per_field = |name: &str, bound: Option<bool>| -> Res<BTreeMap<String, (f64, String)>> {
        let mut out = BTreeMap::new();
        let Some(v) = tab.get(name) else {
            return Ok(out);
        };
        let key = tab.key(name);
        let read = |c: &Ctx, k: &str, x: &Value| match bound {
            Some(lower) => as_bound(c, k, x, lower),
            None => as_f64(c, k, x),
        };
        match v {
            Value::Table(t) => {
                for (f, x) in t {
                    let fk = join(&key, f);
                    check_field(&fk, f)?;
                    out.insert(f.clone(), (read(ctx, &fk, x)?, fk));
                }
            }
            Value::Integer(_) | Value::Float(_) => {
                let x = read(ctx, &key, v)?;
                let targets: Vec<&str> = if bound.is_none() {
                    // An initial guess goes to the learned weight(s).
                    let t: Vec<&str> = weight_fields
                        .iter()
                        .copied()
                        .filter(|w| learn.iter().any(|l| l == w))
                        .collect();
                    if t.is_empty() {
                        return ctx.err(
                            &key,
                            "an initial guess is given for the weight, which is not learned; \
                             add `learn = true`",
                        );
                    }
                    t
                } else {
                    weight_fields.clone()
                };
                for w in targets {
                    out.insert(w.to_string(), (x, key.clone()));
                }
            }
            _ => {
                return wrong_type(
                    ctx,
                    &key,
                    &format!("a number (for the weight) or a table of fields (of: {field_list})"),
                    v,
                )
            }
        }
        Ok(out)
    };
    let init = per_field("init", None)?;
    let lower = per_field("lower", Some(true))?;
    let upper = per_field("upper", Some(false))?;

    let mut fields = Vec::with_capacity(names.len());
    for (f, &value) in names.iter().zip(&vals) {
        let (dl, du) = default_bounds(f);
        let lower = lower.get(f).map_or(dl, |l| l.0);
        let (upper, upper_key) = upper.get(f).cloned().unwrap_or((du, tab.key("upper")));
        let spec = ParamSpec {
            value,
            value_key: tab.key(f),
            learn: learn.iter().any(|l| l == f),
            init: init.get(f).cloned(),
            lower,
            upper,
            upper_key,
        };
        spec.check(ctx, &format!("`{term}.{f}`"))?;
        fields.push((f.clone(), spec));
    }

    // Fixed data.
    let reference = tab.opt("reference", |c, k, v| {
        as_numbers(c, k, v, None, "the reference control, one per control")
    })?;
    let from_footprint = tab.opt("from_footprint", as_bool)?.unwrap_or(false);
    let points = if term == "waypoint" {
        parse_points(ctx, &tab, horizon)?
    } else {
        Vec::new()
    };
    Ok(TermSpec {
        path: path.to_string(),
        term,
        fields,
        has_terminal_weight: terminal_weight.is_some(),
        reference,
        from_footprint,
        points,
    })
}

fn parse_points(ctx: &Ctx, tab: &Tab, horizon: usize) -> Res<Vec<(usize, [f64; 2])>> {
    let expected = "an array of tables { t = STEP, q = [x, y] }";
    let key = tab.key("points");
    let list = tab.need("points", expected, |c, k, v| as_array(c, k, v, expected))?;
    if list.is_empty() {
        return ctx.err(&key, format!("expected at least one waypoint ({expected})"));
    }
    let mut out = Vec::with_capacity(list.len());
    for (k, p) in list.iter().enumerate() {
        let pk = index(&key, k);
        let table = as_table(ctx, &pk, p, "a table { t = STEP, q = [x, y] }")?;
        let pt = Tab {
            ctx,
            path: &pk,
            table,
        };
        pt.check_keys(&["t", "q"], " in a waypoint")?;
        let t = pt.need("t", "an integer time step", as_usize)?;
        if t == 0 || t > horizon {
            return ctx.err(
                &pt.key("t"),
                format!("expected a time step in 1..={horizon} (the horizon), got {t}"),
            );
        }
        let q = pt.need("q", "[x, y] in metres", as_vec2)?;
        out.push((t, q));
    }
    Ok(out)
}
