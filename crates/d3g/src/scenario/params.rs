//! Parameters as scenario files set them: `[dynamics]` entries and objective entries, with
//! their learnable flags, initial guesses and bounds, and the key paths that set them.

use super::terms::{self, TermData, TermKind};
use super::values::{
    as_array, as_bool, as_bound, as_f64, as_numbers, as_str, as_table, as_usize, as_vec2, index,
    join, num, wrong_type, Ctx, Res, Tab,
};
use super::{list_or_none, MIN_POSITIVE, TERM_NAMES};
use crate::cost::DynTerm;
use crate::game::{ParamSource, Robot};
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

/// Whether a table is shared by every robot (`[dynamics]`, `[[objective]]`) or is one
/// robot's own (`robots[i].dynamics`, `robots[i].objective`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scope {
    Global,
    Robot,
}

impl Scope {
    /// The source of a value read at `key` of a table of this scope.
    fn source(self, key: String) -> ParamSource {
        match self {
            Scope::Global => ParamSource::Global(key),
            Scope::Robot => ParamSource::Robot(key),
        }
    }
}

/// One numeric parameter as the scenario sets it.
#[derive(Clone, Debug)]
pub(super) struct ParamSpec {
    pub value: f64,
    value_key: String,
    source: ParamSource,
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
        p.source = self.source.clone();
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
    value: Option<(f64, String, Scope)>,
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
        let (value, value_key, source) = match &self.value {
            Some((v, k, scope)) => (*v, k.clone(), scope.source(k.clone())),
            None => (default, self.key.clone(), ParamSource::Default),
        };
        let (upper, upper_key) = match &self.upper {
            Some((v, k)) => (*v, k.clone()),
            None => (f64::INFINITY, join(&self.key, "upper")),
        };
        ParamSpec {
            value,
            value_key,
            source,
            learn: self.learn.unwrap_or(false),
            init: self.init.clone(),
            lower: self.lower.unwrap_or(MIN_POSITIVE),
            upper,
            upper_key,
        }
    }
}

/// Parses a `dynamics` table: `[dynamics]`, or with `model` a robot's, whose every name
/// must be one of the model's parameters.
pub(super) fn parse_dynamics(
    ctx: &Ctx,
    path: &str,
    v: &Value,
    model: Option<&dyn DynModel>,
) -> Res<BTreeMap<String, DynPartial>> {
    let t = as_table(ctx, path, v, "a table of dynamics parameters")?;
    let scope = if model.is_some() {
        Scope::Robot
    } else {
        Scope::Global
    };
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
                d.value = tab
                    .opt("value", as_f64)?
                    .map(|x| (x, tab.key("value"), scope));
                d.learn = tab.opt("learn", as_bool)?;
                d.init = tab.opt("init", as_f64)?.map(|x| (x, tab.key("init")));
                d.lower = tab.opt("lower", |c, k, v| as_bound(c, k, v, true))?;
                d.upper = tab
                    .opt("upper", |c, k, v| as_bound(c, k, v, false))?
                    .map(|x| (x, tab.key("upper")));
            }
            Value::Integer(_) | Value::Float(_) => {
                d.value = Some((as_f64(ctx, &key, pv)?, key.clone(), scope));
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
#[derive(Clone)]
pub(super) struct TermSpec {
    pub path: String,
    pub term: String,
    kind: &'static TermKind,
    /// `weight`, then `terminal_weight` if given, then the term's parameters in
    /// `param_names` order.
    pub fields: Vec<(String, ParamSpec)>,
    pub has_terminal_weight: bool,
    /// `reference` as given (checked per robot against its controls).
    reference: Option<Vec<f64>>,
    data: TermData,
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
        Ok((self.kind.build)(&self.data))
    }
}

/// Parses an optional array of objective entries at `path` (a list of this `scope`);
/// refuses a term given twice.
pub(super) fn parse_objective_list(
    ctx: &Ctx,
    path: &str,
    v: Option<&Value>,
    horizon: usize,
    scope: Scope,
) -> Res<Vec<TermSpec>> {
    let Some(v) = v else {
        return Ok(Vec::new());
    };
    let what = match scope {
        Scope::Global => "an array of tables ([[objective]] entries)",
        Scope::Robot => "an array of tables ([[robots.objective]] entries)",
    };
    let list = as_array(ctx, path, v, what)?;
    let mut out: Vec<TermSpec> = Vec::with_capacity(list.len());
    for (k, e) in list.iter().enumerate() {
        let spec = parse_entry(ctx, &index(path, k), e, horizon, scope)?;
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

/// One objective entry: its term, numeric fields (with flags, guesses and bounds) and data.
fn parse_entry(ctx: &Ctx, path: &str, v: &Value, horizon: usize, scope: Scope) -> Res<TermSpec> {
    let table = as_table(ctx, path, v, "a table (an objective entry)")?;
    let tab = Tab { ctx, path, table };
    let kind = entry_kind(&tab)?;
    let proto = kind.prototype();
    let mut allowed: Vec<&str> = ENTRY_KEYS.to_vec();
    allowed.extend(proto.param_names().iter().copied());
    allowed.extend(kind.data_keys.iter().copied());
    tab.check_keys(&allowed, &format!(" for term `{}`", kind.name))?;

    let fields = Fields::read(&tab, kind.name, proto.as_ref())?;
    let learn = parse_learn(&tab, &fields)?;
    let init = per_field(&tab, &fields, &learn, "init", None)?;
    let lower = per_field(&tab, &fields, &learn, "lower", Some(true))?;
    let upper = per_field(&tab, &fields, &learn, "upper", Some(false))?;
    let given = PerField { init, lower, upper };
    let specs = fields.specs(&tab, kind, scope, &learn, &given)?;

    let (reference, data) = parse_data(&tab, kind, horizon)?;
    Ok(TermSpec {
        path: path.to_string(),
        term: kind.name.to_string(),
        kind,
        fields: specs,
        has_terminal_weight: fields.weights == 2,
        reference,
        data,
    })
}

/// The registered term `term = "…"` names.
fn entry_kind(tab: &Tab) -> Res<&'static TermKind> {
    let term = tab.need("term", "a term name", as_str)?;
    terms::kind(term).ok_or_else(|| {
        tab.ctx.error(
            &tab.key("term"),
            format!(
                "unknown term `{term}`; expected one of: {}",
                TERM_NAMES.join(", ")
            ),
        )
    })
}

/// An entry's numeric fields: `weight`, `terminal_weight` if given, the term's parameters.
struct Fields<'a> {
    term: &'a str,
    ctx: &'a Ctx<'a>,
    names: Vec<String>,
    values: Vec<f64>,
    /// Whether the entry gives the value (else it is the term's default).
    given: Vec<bool>,
    /// How many of `names` are weights (1, or 2 with `terminal_weight`).
    weights: usize,
}

impl<'a> Fields<'a> {
    fn read(tab: &Tab<'a>, term: &'a str, proto: &dyn DynTerm) -> Res<Self> {
        let ctx = tab.ctx;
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
        let mut fields = Fields {
            term,
            ctx,
            names: vec!["weight".into()],
            values: vec![weight],
            given: vec![true],
            weights: 1,
        };
        if let Some(tw) = terminal_weight {
            fields.names.push("terminal_weight".into());
            fields.values.push(tw);
            fields.given.push(true);
            fields.weights = 2;
        }
        for (p, d) in proto.param_names().iter().zip(proto.default_params()) {
            let v = tab.opt(p, as_f64)?;
            fields.names.push(p.to_string());
            fields.values.push(v.unwrap_or(d));
            fields.given.push(v.is_some());
        }
        Ok(fields)
    }

    fn weight_fields(&self) -> &[String] {
        &self.names[..self.weights]
    }

    fn list(&self) -> String {
        self.names.join(", ")
    }

    /// Refuses `f` (named at `key`) unless it is one of the fields.
    fn check(&self, key: &str, f: &str) -> Res<()> {
        if self.names.iter().any(|n| n == f) {
            Ok(())
        } else if f == "terminal_weight" {
            self.ctx.err(
                key,
                "terminal_weight is tied to weight (the same parameter); give `terminal_weight` \
                 to set it separately",
            )
        } else {
            self.ctx.err(
                key,
                format!(
                    "`{f}` is not a numeric field of term `{}`; expected one of: {}",
                    self.term,
                    self.list()
                ),
            )
        }
    }

    /// Every field's parameter, checked against its bounds.
    fn specs(
        &self,
        tab: &Tab,
        kind: &TermKind,
        scope: Scope,
        learn: &[String],
        given: &PerField,
    ) -> Res<Vec<(String, ParamSpec)>> {
        let mut out = Vec::with_capacity(self.names.len());
        for ((f, &value), &explicit) in self.names.iter().zip(&self.values).zip(&self.given) {
            let (dl, du) = kind.default_bounds(f);
            let lower = given.lower.get(f).map_or(dl, |l| l.0);
            let (upper, upper_key) = given
                .upper
                .get(f)
                .cloned()
                .unwrap_or((du, tab.key("upper")));
            let spec = ParamSpec {
                value,
                value_key: tab.key(f),
                source: if explicit {
                    scope.source(tab.key(f))
                } else {
                    ParamSource::Default
                },
                learn: learn.iter().any(|l| l == f),
                init: given.init.get(f).cloned(),
                lower,
                upper,
                upper_key,
            };
            spec.check(tab.ctx, &format!("`{}.{f}`", self.term))?;
            out.push((f.clone(), spec));
        }
        Ok(out)
    }
}

/// `learn`: `true` (the weights), `false` or a list of field names.
fn parse_learn(tab: &Tab, fields: &Fields) -> Res<Vec<String>> {
    let mut learn: Vec<String> = Vec::new();
    let Some(lv) = tab.get("learn") else {
        return Ok(learn);
    };
    let key = tab.key("learn");
    match lv {
        Value::Boolean(true) => learn.extend(fields.weight_fields().iter().cloned()),
        Value::Boolean(false) => {}
        Value::Array(a) => {
            for (k, f) in a.iter().enumerate() {
                let fk = index(&key, k);
                let f = as_str(tab.ctx, &fk, f)?;
                fields.check(&fk, f)?;
                learn.push(f.to_string());
            }
        }
        _ => {
            return wrong_type(
                tab.ctx,
                &key,
                &format!(
                    "true, false or a list of field names (of: {})",
                    fields.list()
                ),
                lv,
            )
        }
    }
    Ok(learn)
}

/// A per-field key's values with the keys that gave them, by field name.
type ByField = BTreeMap<String, (f64, String)>;

/// What `init`, `lower` and `upper` give.
struct PerField {
    init: ByField,
    lower: ByField,
    upper: ByField,
}

/// `init`, `lower` or `upper` (`bound`: `Some(is_lower)`): a number (for the weights) or a
/// table per field.
fn per_field(
    tab: &Tab,
    fields: &Fields,
    learn: &[String],
    name: &str,
    bound: Option<bool>,
) -> Res<ByField> {
    let ctx = tab.ctx;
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
                fields.check(&fk, f)?;
                out.insert(f.clone(), (read(ctx, &fk, x)?, fk));
            }
        }
        Value::Integer(_) | Value::Float(_) => {
            let x = read(ctx, &key, v)?;
            let weights = fields.weight_fields();
            let targets: Vec<&String> = if bound.is_none() {
                // An initial guess goes to the learned weight(s).
                let t: Vec<&String> = weights.iter().filter(|w| learn.contains(w)).collect();
                if t.is_empty() {
                    return ctx.err(
                        &key,
                        "an initial guess is given for the weight, which is not learned; \
                         add `learn = true`",
                    );
                }
                t
            } else {
                weights.iter().collect()
            };
            for w in targets {
                out.insert(w.clone(), (x, key.clone()));
            }
        }
        _ => {
            return wrong_type(
                ctx,
                &key,
                &format!(
                    "a number (for the weight) or a table of fields (of: {})",
                    fields.list()
                ),
                v,
            )
        }
    }
    Ok(out)
}

/// The entry's fixed data (the keys of `kind.data_keys`), and `reference` as given.
fn parse_data(tab: &Tab, kind: &TermKind, horizon: usize) -> Res<(Option<Vec<f64>>, TermData)> {
    let mut reference = None;
    let mut data = TermData::default();
    for key in kind.data_keys {
        match *key {
            "reference" => {
                reference = tab.opt("reference", |c, k, v| {
                    as_numbers(c, k, v, None, "the reference control, one per control")
                })?;
                data.reference = reference.clone().unwrap_or_default();
            }
            "from_footprint" => {
                data.from_footprint = tab.opt("from_footprint", as_bool)?.unwrap_or(false);
            }
            "points" => data.points = parse_points(tab.ctx, tab, horizon)?,
            other => unreachable!("no reader for the data key `{other}`"),
        }
    }
    Ok((reference, data))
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
