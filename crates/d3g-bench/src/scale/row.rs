//! The study's rows: one measurement ([`ScaleRow`]), a measurement or a skip with its
//! memory peak ([`StudyRow`], the rows of `scale.json`), and a line of `scale.csv`.

use crate::csv::opt_num;
use crate::timing::Timing;
use d3g::forward::Status;
use serde::Serialize;

/// One measurement of the study.
#[derive(Debug, Clone, Serialize)]
pub struct ScaleRow {
    /// Method name.
    pub method: &'static str,
    /// Graph name.
    pub graph: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: usize,
    /// Largest number of neighbours.
    pub max_degree: usize,
    /// Unknowns of the joint KKT system.
    pub unknowns: usize,
    /// Whole iteration (ikkt: its solution).
    pub total: Timing,
    /// Forward part (median, s); `None` for ikkt.
    pub forward_median: Option<f64>,
    /// Backward part incl. the KKT evaluation (median, s); `None` for ikkt.
    pub backward_median: Option<f64>,
    /// Forward status of the last timed iteration (ikkt: its status).
    pub forward_status: Status,
    /// Backward status of the last timed iteration.
    pub backward_status: Status,
    /// Forward iterations or rounds of the last timed iteration, where known.
    pub forward_iterations: Option<usize>,
    /// Backward rounds of the last timed iteration (0 for direct/dense).
    pub backward_rounds: usize,
    /// Backward relative residual of the last timed iteration.
    pub backward_residual: f64,
    /// Messages per robot per iteration (distributed methods).
    pub messages_per_robot: Option<f64>,
    /// Payload bytes per robot per iteration (distributed methods).
    pub bytes_per_robot: Option<f64>,
    /// Of the messages per robot, those of the max-consensus of global stopping rules.
    pub consensus_messages_per_robot: Option<f64>,
    /// Communication rounds of the iteration (distributed methods).
    pub rounds: Option<u64>,
    /// Per iteration, the most any robot spent inside its own steps (median over the timed
    /// iterations, s). ikkt: the slowest robot's problem.
    pub robot_max: Option<f64>,
    /// Per iteration, the mean over robots of the time inside their own steps (median, s).
    pub robot_mean: Option<f64>,
    /// Per iteration, the time outside the robots' steps (median, s): KKT evaluation,
    /// per-robot factorisations and bookkeeping the current code runs centrally, although
    /// each robot's share of it reads only its own and its neighbours' data.
    pub outside_agents: Option<f64>,
    /// Timed iterations.
    pub runs: usize,
    /// Caveats (caps reached, …).
    pub note: String,
}

impl ScaleRow {
    /// Whether a solver stopped at its cap (or otherwise did not converge).
    pub fn capped(&self) -> bool {
        !self.forward_status.is_converged() || !self.backward_status.is_converged()
    }
}

/// One row of the study's files: a measurement or a skipped configuration.
#[derive(Debug, Clone, Serialize)]
pub struct StudyRow {
    /// Method name.
    pub method: String,
    /// Graph name.
    pub graph: String,
    /// Robots.
    pub robots: usize,
    /// Heap peak of the configuration above what was live before it (MiB).
    pub peak_mib: Option<f64>,
    /// Why it was not run.
    pub skipped: Option<String>,
    /// The measurement, if it was run.
    pub measured: Option<ScaleRow>,
}

/// A line of `scale.csv` / `large.csv` (its columns, in order); a skipped configuration
/// has only its method, graph, robots and reason.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ScaleCsvRow {
    /// Method name.
    pub method: String,
    /// Graph name.
    pub graph: String,
    /// Robots.
    pub robots: usize,
    /// Horizon.
    pub horizon: Option<usize>,
    /// Largest number of neighbours.
    pub max_degree: Option<usize>,
    /// Unknowns of the joint KKT system.
    pub unknowns: Option<usize>,
    /// Median whole iteration (s).
    #[serde(serialize_with = "opt_num")]
    pub total_median_s: Option<f64>,
    /// Fastest (s).
    #[serde(serialize_with = "opt_num")]
    pub total_min_s: Option<f64>,
    /// Slowest (s).
    #[serde(serialize_with = "opt_num")]
    pub total_max_s: Option<f64>,
    /// Median forward part (s).
    #[serde(serialize_with = "opt_num")]
    pub forward_median_s: Option<f64>,
    /// Median backward part (s).
    #[serde(serialize_with = "opt_num")]
    pub backward_median_s: Option<f64>,
    /// Forward status of the last timed iteration.
    pub forward_status: Option<Status>,
    /// Backward status of the last timed iteration.
    pub backward_status: Option<Status>,
    /// Backward rounds.
    pub backward_rounds: Option<usize>,
    /// Backward relative residual.
    #[serde(serialize_with = "opt_num")]
    pub backward_residual: Option<f64>,
    /// Messages per robot per iteration.
    #[serde(serialize_with = "opt_num")]
    pub messages_per_robot: Option<f64>,
    /// Payload bytes per robot per iteration.
    #[serde(serialize_with = "opt_num")]
    pub bytes_per_robot: Option<f64>,
    /// Slowest robot's own compute (median, s).
    #[serde(serialize_with = "opt_num")]
    pub robot_max_s: Option<f64>,
    /// Mean robot's own compute (median, s).
    #[serde(serialize_with = "opt_num")]
    pub robot_mean_s: Option<f64>,
    /// Time outside the robots' steps (median, s).
    #[serde(serialize_with = "opt_num")]
    pub outside_agents_s: Option<f64>,
    /// Heap peak (MiB).
    #[serde(serialize_with = "opt_num")]
    pub peak_mib: Option<f64>,
    /// Timed iterations.
    pub runs: Option<usize>,
    /// Why it was not run.
    pub skipped: String,
    /// Caveats.
    pub note: String,
    /// Forward iterations, where known.
    pub forward_iterations: Option<usize>,
    /// Consensus messages per robot.
    #[serde(serialize_with = "opt_num")]
    pub consensus_messages_per_robot: Option<f64>,
    /// Communication rounds.
    pub rounds: Option<u64>,
}

impl From<&StudyRow> for ScaleCsvRow {
    fn from(r: &StudyRow) -> Self {
        let Some(x) = &r.measured else {
            return ScaleCsvRow {
                method: r.method.clone(),
                graph: r.graph.clone(),
                robots: r.robots,
                skipped: r.skipped.clone().unwrap_or_default(),
                ..Default::default()
            };
        };
        ScaleCsvRow {
            method: x.method.to_string(),
            graph: x.graph.clone(),
            robots: x.robots,
            horizon: Some(x.horizon),
            max_degree: Some(x.max_degree),
            unknowns: Some(x.unknowns),
            total_median_s: Some(x.total.median),
            total_min_s: Some(x.total.min),
            total_max_s: Some(x.total.max),
            forward_median_s: x.forward_median,
            backward_median_s: x.backward_median,
            forward_status: Some(x.forward_status),
            backward_status: Some(x.backward_status),
            backward_rounds: Some(x.backward_rounds),
            backward_residual: Some(x.backward_residual),
            messages_per_robot: x.messages_per_robot,
            bytes_per_robot: x.bytes_per_robot,
            robot_max_s: x.robot_max,
            robot_mean_s: x.robot_mean,
            outside_agents_s: x.outside_agents,
            peak_mib: r.peak_mib,
            runs: Some(x.runs),
            skipped: String::new(),
            note: x.note.clone(),
            forward_iterations: x.forward_iterations,
            consensus_messages_per_robot: x.consensus_messages_per_robot,
            rounds: x.rounds,
        }
    }
}
