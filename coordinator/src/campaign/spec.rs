//! The campaign file format (TOML). Parsing only: every rule that needs the
//! scenario (edges, bodies, h) is checked in `plan`.

use serde::Deserialize;
use std::fmt;

/// A validation or parse error of a campaign file: `file: field = value: reason`
/// (the same shape as the scenario's `ScenarioError`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field} = {value}: {reason}")]
pub struct CampaignError {
    pub file: String,
    pub field: String,
    pub value: String,
    pub reason: String,
}

impl CampaignError {
    pub fn new(
        file: &str,
        field: impl Into<String>,
        value: impl fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        use visync_core::scenario::{clip, MAX_ECHO};
        CampaignError {
            file: file.into(),
            field: clip(&field.into(), MAX_ECHO),
            value: clip(&value.to_string(), MAX_ECHO),
            reason: clip(&reason.into(), 8 * MAX_ECHO),
        }
    }
}

/// A campaign: a base scenario, cases (overrides, sweeps, events), expectations.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Base scenario, relative to the campaign file (cases may name another).
    pub scenario: Option<String>,
    /// Default backend of the cases.
    pub backend: Option<BackendName>,
    /// Default process layout (`agents` backend only).
    pub processes: Option<ProcessesSpec>,
    /// Record every step in `run.mcap` (event tests); default: `samples` evenly spaced.
    #[serde(default)]
    pub record_every_step: bool,
    /// Recorded samples per case when not every step is recorded (default 1000).
    pub samples: Option<usize>,
    /// Write each case's PNG figures next to its recording (default false).
    #[serde(default)]
    pub figures: bool,
    /// Overrides applied to every case (before the case's own).
    #[serde(default)]
    pub set: toml::Table,
    /// Expectations every case must meet (in addition to its own).
    #[serde(default)]
    pub expect: Vec<ExpectSpec>,
    pub cases: Vec<CaseSpec>,
    /// Cross-case expectations.
    #[serde(default)]
    pub compare: Vec<CompareSpec>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendName {
    Inproc,
    Agents,
    Fmu,
    Ssp,
}

impl BackendName {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendName::Inproc => "inproc",
            BackendName::Agents => "agents",
            BackendName::Fmu => "fmu",
            BackendName::Ssp => "ssp",
        }
    }
}

/// `processes = N` (bodies spread over N processes) or explicit groups of body ids.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum ProcessesSpec {
    Count(u32),
    Groups(Vec<Vec<u32>>),
}

/// `seeds = N` (0..N) or `seeds = [..]`: Monte Carlo over `noise.seed`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum SeedsSpec {
    Count(u64),
    List(Vec<u64>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub scenario: Option<String>,
    pub backend: Option<BackendName>,
    pub processes: Option<ProcessesSpec>,
    /// Overrides by path: `"bodies.3.gains.k_c" = 20.0`.
    #[serde(default)]
    pub set: toml::Table,
    /// Cartesian sweep: path → list of values.
    #[serde(default)]
    pub matrix: toml::Table,
    /// Linked sweep: every list has the same length and they advance
    /// together (one dimension of the product), e.g. one gain on every body.
    #[serde(default)]
    pub zip: toml::Table,
    pub seeds: Option<SeedsSpec>,
    #[serde(default)]
    pub events: Vec<EventSpec>,
    #[serde(default)]
    pub expect: Vec<ExpectSpec>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Replace the leader's velocity by `velocity` from this step on.
    LeaderVelocity,
    /// Give the leader its scenario profile back.
    LeaderProfile,
    /// Frames of `edge` are invalid from this step on (the observer coasts).
    DropEdge,
    RestoreEdge,
    /// Set the pixel noise standard deviation to `std`.
    PixelNoise,
    /// Process faults on the agent process hosting `body`: kill it / restart
    /// it (cold) / pause it / resume it (warm); `inproc` runs their twin.
    KillAgent,
    RestartAgent,
    PauseAgent,
    ResumeAgent,
    /// Displace the estimate `ḡ` of `edge` by `offset` (`[p; rotation
    /// vector]`, `ḡ ← ḡ · (exp(r̂), p)`): an initial estimation error when
    /// at step 0 (`visync roa`). `inproc` backend only.
    EstimateError,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventSpec {
    /// The campaign's name of the event, with its payload fields below; or
    /// `action` instead.
    pub kind: Option<EventKind>,
    /// Any event of the core (`visync_core::events::Action`) in the event
    /// script's shape, e.g. `action = { pixel_std = 0.1 }`: every event
    /// type, with no campaign-specific name.
    pub action: Option<visync_core::events::Action>,
    /// Time (s); must be a multiple of the scenario's h.
    pub at: Option<f64>,
    /// Or the step index directly.
    pub step: Option<u64>,
    #[serde(default, deserialize_with = "visync_core::strict::opt_array")]
    pub velocity: Option<[f64; 6]>,
    /// `[observer, target]` body ids.
    #[serde(default, deserialize_with = "visync_core::strict::opt_array")]
    pub edge: Option<[u32; 2]>,
    pub std: Option<f64>,
    pub body: Option<u32>,
    /// `estimate_error`: `[p_x, p_y, p_z, r_x, r_y, r_z]` (m, rotation vector in rad).
    pub offset: Option<[f64; 6]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExpectKind {
    /// Rotation settle time (s) of an edge or every edge.
    RotationSettle,
    /// Position settle time (s), pose laws.
    PositionSettle,
    /// Final rotation error (deg).
    FinalRotationError,
    /// Final position error ‖p_ij − d_ij‖ (m), pose laws.
    FinalPositionError,
    /// ‖x‖_L2.
    L2Norm,
    /// Final ‖x(K)‖.
    FinalErrorNorm,
    /// The run did not diverge.
    NoDivergence,
    /// Minimum distance between an observer and its target (m).
    MinDistance,
    /// Measured L2 gain ‖x‖_L2 / ‖w‖_L2 ≤ certified κ.
    L2Gain,
    /// `‖x‖_L2 ≤ √(κ²‖w‖²_L2 + U(0))`: the dissipation inequality from the
    /// scenario's own initial state (storage U(0) of `visync gains`' certificate).
    L2Dissipation,
    /// Whether the run was aborted (`value`, default false).
    Aborted,
    /// Steps without a valid frame (count) of an edge or every edge.
    UnmeasuredSteps,
    /// The final state fingerprint equals `sha256`.
    FinalStateSha256,
    /// Whether the run diverged (`value`, default true): pins a known
    /// divergence, so that it becoming stable is noticed too.
    Diverged,
    /// Steps whose `pose_fit` reconstruction fell back to first order, of an edge or every edge.
    FitFallbacks,
}

impl ExpectKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ExpectKind::RotationSettle => "rotation_settle",
            ExpectKind::PositionSettle => "position_settle",
            ExpectKind::FinalRotationError => "final_rotation_error",
            ExpectKind::FinalPositionError => "final_position_error",
            ExpectKind::L2Norm => "l2_norm",
            ExpectKind::FinalErrorNorm => "final_error_norm",
            ExpectKind::NoDivergence => "no_divergence",
            ExpectKind::MinDistance => "min_distance",
            ExpectKind::L2Gain => "l2_gain",
            ExpectKind::L2Dissipation => "l2_dissipation",
            ExpectKind::Aborted => "aborted",
            ExpectKind::UnmeasuredSteps => "unmeasured_steps",
            ExpectKind::FinalStateSha256 => "final_state_sha256",
            ExpectKind::Diverged => "diverged",
            ExpectKind::FitFallbacks => "fit_fallbacks",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectSpec {
    pub kind: ExpectKind,
    /// `[observer, target]`; absent = every edge (the worst one is reported).
    #[serde(default, deserialize_with = "visync_core::strict::opt_array")]
    pub edge: Option<[u32; 2]>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    /// `approx` within `rel_tol` (default 0.01).
    pub approx: Option<f64>,
    pub rel_tol: Option<f64>,
    /// κ for `l2_gain`; without it, the one `visync gains` certifies.
    pub kappa: Option<f64>,
    /// For `aborted` (default false) and `diverged` (default true).
    pub value: Option<bool>,
    /// For `final_state_sha256`.
    pub sha256: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompareMetric {
    L2ErrorNorm,
    FinalErrorNorm,
    MinEdgeDistanceM,
    MaxRotationSettleS,
    MaxPositionSettleS,
    MaxFinalRotationErrorDeg,
    MaxFinalPositionErrorM,
    FinalStateSha256,
}

impl CompareMetric {
    pub fn as_str(self) -> &'static str {
        match self {
            CompareMetric::L2ErrorNorm => "l2_error_norm",
            CompareMetric::FinalErrorNorm => "final_error_norm",
            CompareMetric::MinEdgeDistanceM => "min_edge_distance_m",
            CompareMetric::MaxRotationSettleS => "max_rotation_settle_s",
            CompareMetric::MaxPositionSettleS => "max_position_settle_s",
            CompareMetric::MaxFinalRotationErrorDeg => "max_final_rotation_error_deg",
            CompareMetric::MaxFinalPositionErrorM => "max_final_position_error_m",
            CompareMetric::FinalStateSha256 => "final_state_sha256",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum CompareOp {
    #[serde(rename = "<")]
    Lt,
    #[serde(rename = "<=")]
    Le,
    #[serde(rename = "==")]
    Eq,
    #[serde(rename = "!=")]
    Ne,
    #[serde(rename = ">=")]
    Ge,
    #[serde(rename = ">")]
    Gt,
}

impl CompareOp {
    pub fn as_str(self) -> &'static str {
        match self {
            CompareOp::Lt => "<",
            CompareOp::Le => "<=",
            CompareOp::Eq => "==",
            CompareOp::Ne => "!=",
            CompareOp::Ge => ">=",
            CompareOp::Gt => ">",
        }
    }
}

/// `left.metric op right.metric`, both names of (expanded) cases.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompareSpec {
    pub name: Option<String>,
    pub left: String,
    pub op: CompareOp,
    pub right: String,
    pub metric: CompareMetric,
}

/// Parse the text of a campaign file; errors carry the key path and line.
pub fn parse(text: &str, file: &str) -> Result<CampaignFile, CampaignError> {
    // Syntax first, so that a syntax error is not reported as a field's.
    if let Err(e) = text.parse::<toml::Table>() {
        let se = visync_core::scenario::toml_syntax_error(text, file, &e);
        return Err(CampaignError::new(file, se.field, se.value, se.reason));
    }
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let (field, value, reason) = visync_core::scenario::toml_error_parts(text, e);
        CampaignError::new(file, field, value, reason)
    })
}
