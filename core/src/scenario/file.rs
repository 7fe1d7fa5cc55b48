//! The scenario file format (TOML): serde types, defaults and the JSON Schema.

use super::*;
use crate::strict;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::fmt;

/// A visync scenario: bodies, visibility graph, law, leader motion.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Scenario name (default output directory `out/<name>/`): a file name of
    /// letters, digits, `_`, `-`, `.`, not starting with `.`, ≤ 100 characters.
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Simulated time (s), ≤ 1e6, at most 1e10 steps. Every number of a
    /// scenario is finite with magnitude ≤ 1e6; positive parameters ≥ 1e-9.
    pub duration: f64,
    /// Sampling period h (s), in [1e-9, 1e6].
    #[serde(default = "default_h")]
    pub h: f64,
    pub law: LawSpec,
    #[serde(default)]
    pub simulation: SimulationSpec,
    #[serde(default)]
    pub noise: NoiseSpec,
    #[serde(default)]
    pub metrics: MetricsSpec,
    /// Camera, features, gains shared by every body unless it overrides them.
    #[serde(default)]
    pub defaults: BodyDefaults,
    /// At most 10 000 bodies (and 10 000 edges).
    pub bodies: Vec<BodySpec>,
    /// Visibility edges: `observer` sees `target` ((target, observer) ∈ E).
    #[serde(default)]
    pub edges: Vec<EdgeSpec>,
    /// Leader velocity segments; default: `[v; 0]` (attitude) or `V_d` (pose).
    #[serde(default)]
    pub leader: Vec<SegmentSpec>,
}

fn default_h() -> f64 {
    1e-3
}
fn default_true() -> bool {
    true
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LawName {
    Attitude,
    Pose,
    /// (5.3): attitude synchronisation with a linear velocity observer.
    VelocityObserver,
    /// (5.11): leaderless attitude synchronisation, ring visibility (Assumption 2).
    RingAttitude,
    /// (5.17): dynamic pose synchronisation, Newton–Euler followers.
    DynamicPose,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LawSpec {
    pub kind: LawName,
    /// Common linear body velocity v (attitude law); |v_k| ≤ 1e6.
    #[serde(default, deserialize_with = "strict::opt_array")]
    pub v: Option<[f64; 3]>,
    /// Target body velocity V_d = [v; ω] (pose law); |V_k| ≤ 1e6.
    #[serde(default, deserialize_with = "strict::opt_array")]
    pub v_d: Option<[f64; 6]>,
    /// Add V_d to the observer input (pose law); false = the law as printed.
    #[serde(default = "default_true")]
    pub feedforward: bool,
    /// Velocity-observer gain k_v (velocity_observer law).
    pub k_v: Option<f64>,
    /// Known angular frequencies w_l (rad/s) of the leader's velocity model
    /// (5.1) (velocity_observer law; default: those of the leader profile).
    pub frequencies: Option<Vec<f64>>,
    /// Common gain k of the ring law (5.11).
    pub k: Option<f64>,
    /// Velocity-error gain k_a of the dynamic law (5.16).
    pub k_a: Option<f64>,
    /// Collision avoidance / visibility maintenance (5.20)–(5.22) (pose laws).
    pub avoidance: Option<AvoidanceSpec>,
}

/// Potentials (5.20)–(5.21), evaluated on the estimated relative poses.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AvoidanceSpec {
    /// Collision distance r_c (m).
    pub r_c: f64,
    /// Distance R_c > r_c below which the collision potential acts (m).
    #[serde(rename = "R_c")]
    pub big_r_c: f64,
    /// Visibility potential: angle χ_m (deg) from which it acts; absent = off.
    pub chi_m_deg: Option<f64>,
    /// Visibility potential: maximum view angle χ_M (deg) > χ_m.
    #[serde(rename = "chi_M_deg")]
    pub chi_big_m_deg: Option<f64>,
    /// Scale of the potential terms relative to k_c (default 1, as (5.22)).
    pub gain: Option<f64>,
}

/// Mass and inertia of a Newton–Euler body (dynamic_pose law).
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DynamicsSpec {
    /// Mass m (kg).
    pub mass: f64,
    /// Inertia tensor J (kg m²): principal moments `[Jx, Jy, Jz]` or a full 3×3 matrix.
    pub inertia: InertiaSpec,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum InertiaSpec {
    // Untagged variants are matched against buffered content, whose
    // sequences already refuse surplus elements.
    Diagonal([f64; 3]),
    Full([[f64; 3]; 3]),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reconstruction {
    /// `e_e = J† (f − f̄)` from the image (Appendix A).
    #[default]
    Image,
    /// Exact `e_e` from the true relative pose (analysis only).
    Oracle,
    /// `e_e = e(ḡ⁻¹ ĝ)`, `ĝ` the Gauss–Newton fit of the pose to the image,
    /// warm-started from `ḡ`; the first-order `e_e` when the fit fails.
    PoseFit,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ObserverStart {
    /// The true relative pose.
    #[default]
    Truth,
    /// The desired relative pose `g_is⁻¹ (I, d_ij)`.
    Desired,
    /// Gauss–Newton fit on the first image, from the desired pose.
    PoseFit,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulationSpec {
    #[serde(default)]
    pub reconstruction: Reconstruction,
    #[serde(default)]
    pub observer_start: ObserverStart,
    /// Project inputs on the plane: keep (v_x, v_y, ω_z).
    #[serde(default)]
    pub planar: bool,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoiseSpec {
    /// Standard deviation of additive image noise (image units).
    #[serde(default)]
    pub pixel_std: f64,
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MetricsSpec {
    #[serde(default = "default_pos_thr")]
    pub position_threshold: f64,
    #[serde(default = "default_rot_thr")]
    pub rotation_threshold_deg: f64,
    /// A run whose ‖x‖ or any position exceeds this is declared diverged
    /// (in [1e-9, 1e12]).
    #[serde(default = "default_bound")]
    pub divergence_bound: f64,
}

fn default_pos_thr() -> f64 {
    0.05
}
fn default_rot_thr() -> f64 {
    1.0
}
fn default_bound() -> f64 {
    1e6
}

impl Default for MetricsSpec {
    fn default() -> Self {
        MetricsSpec {
            position_threshold: default_pos_thr(),
            rotation_threshold_deg: default_rot_thr(),
            divergence_bound: default_bound(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CameraKind {
    Pinhole,
    Panoramic,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MirrorKind {
    Physical,
    Unbounded,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub model: CameraKind,
    /// Focal length λ (default 1 pinhole, 400 panoramic), in [1e-9, 1e6].
    pub lambda: Option<f64>,
    /// Mirror parameter a (panoramic, default 0.0281), in [1e-9, 1e6].
    pub a: Option<f64>,
    /// Mirror parameter b (panoramic, default 0.0234), in [1e-9, 1e6].
    pub b: Option<f64>,
    /// Full view angle (deg) around the sensor z axis; absent = unlimited.
    pub fov_deg: Option<f64>,
    /// Panoramic: "physical" (default) images only what the real mirror
    /// reflects (c ∈ (0, 1) in (2.8), within the rim); "unbounded"
    /// evaluates (2.8) wherever it is defined (an idealisation).
    pub mirror: Option<MirrorKind>,
    /// Panoramic, physical mirror: rim radius (m), default 0.03.
    pub rim_radius: Option<f64>,
    /// Replaced by `mirror`; kept only to refuse it with a clear message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(skip)]
    pub mirror_cone: Option<bool>,
    /// Camera mounting pose in the body.
    #[serde(default)]
    pub mount: MountSpec,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MountSpec {
    #[serde(default, deserialize_with = "strict::array")]
    pub position: [f64; 3],
    /// Rotation vector ξθ (rad).
    #[serde(default, deserialize_with = "strict::array")]
    pub rotation: [f64; 3],
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GainsSpec {
    /// Control gain k_c, in [1e-9, 1e6].
    pub k_c: f64,
    /// Observer gain k_e, in [1e-9, 1e6].
    pub k_e: f64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BodyDefaults {
    pub camera: Option<CameraSpec>,
    #[serde(default, deserialize_with = "strict::opt_vec_of_arrays")]
    pub features: Option<Vec<[f64; 3]>>,
    pub gains: Option<GainsSpec>,
    pub dynamics: Option<DynamicsSpec>,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BodySpec {
    /// Body id: bodies are numbered 1..n in file order; 1 is the leader.
    pub id: u32,
    /// Initial position in the world (m), |p_k| ≤ 1e6.
    #[serde(deserialize_with = "strict::array")]
    pub position: [f64; 3],
    /// Initial attitude as a rotation vector ξθ (rad).
    #[serde(default, deserialize_with = "strict::array")]
    pub rotation: [f64; 3],
    pub camera: Option<CameraSpec>,
    /// Feature points in the body frame (m), 4 to 8, |p_k| ≤ 1e6.
    #[serde(default, deserialize_with = "strict::opt_vec_of_arrays")]
    pub features: Option<Vec<[f64; 3]>>,
    pub gains: Option<GainsSpec>,
    /// Mass and inertia (dynamic_pose followers).
    pub dynamics: Option<DynamicsSpec>,
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EdgeSpec {
    /// Body i that sees.
    pub observer: u32,
    /// Body j that is seen.
    pub target: u32,
    /// Desired bias d_ij (position of j in i's frame at synchronisation).
    #[serde(default, deserialize_with = "strict::array")]
    pub d: [f64; 3],
}

/// One velocity component: a number, or `{ c, sin = [[a, w]...], cos = [[b, w]...] }`
/// (a non-empty table: `{}` or `[]` is not a number).
#[derive(Debug, Clone, Serialize, JsonSchema)]
#[serde(untagged)]
pub enum ComponentSpec {
    Constant(f64),
    Expr(ExprSpec),
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExprSpec {
    #[serde(default)]
    pub c: f64,
    /// Terms `a sin(w t)` as `[a, w]`.
    #[serde(default, deserialize_with = "strict::vec_of_arrays")]
    pub sin: Vec<[f64; 2]>,
    /// Terms `b cos(w t)` as `[b, w]`.
    #[serde(default, deserialize_with = "strict::vec_of_arrays")]
    pub cos: Vec<[f64; 2]>,
}

impl<'de> Deserialize<'de> for ComponentSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{self, MapAccess, Visitor};
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = ComponentSpec;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a non-empty table { c, sin = [[a, w]], cos = [[b, w]] }")
            }
            fn visit_f64<E: de::Error>(self, x: f64) -> Result<Self::Value, E> {
                Ok(ComponentSpec::Constant(x))
            }
            fn visit_i64<E: de::Error>(self, x: i64) -> Result<Self::Value, E> {
                Ok(ComponentSpec::Constant(x as f64))
            }
            fn visit_u64<E: de::Error>(self, x: u64) -> Result<Self::Value, E> {
                Ok(ComponentSpec::Constant(x as f64))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
                #[derive(Deserialize)]
                #[serde(deny_unknown_fields)]
                struct Raw {
                    c: Option<f64>,
                    sin: Option<Vec<strict::Exact<f64, 2>>>,
                    cos: Option<Vec<strict::Exact<f64, 2>>>,
                }
                let r = Raw::deserialize(de::value::MapAccessDeserializer::new(map))?;
                // `{}` would silently be the constant 0.
                if r.c.is_none() && r.sin.is_none() && r.cos.is_none() {
                    return Err(de::Error::custom(
                        "an empty table is not a velocity component: give a number, c, sin or cos",
                    ));
                }
                let terms = |v: Option<Vec<strict::Exact<f64, 2>>>| {
                    v.unwrap_or_default().into_iter().map(|e| e.0).collect()
                };
                Ok(ComponentSpec::Expr(ExprSpec {
                    c: r.c.unwrap_or(0.0),
                    sin: terms(r.sin),
                    cos: terms(r.cos),
                }))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Start time (s); the segment lasts until the next one starts.
    pub start: f64,
    /// Body velocity [v_x, v_y, v_z, ω_x, ω_y, ω_z].
    #[serde(deserialize_with = "strict::array")]
    pub velocity: [ComponentSpec; 6],
}

/// The JSON Schema of the scenario format (`visync schema`).
pub fn json_schema() -> schemars::schema::RootSchema {
    schemars::schema_for!(ScenarioFile)
}

/// Field path, offending value and reason (with its line) of a TOML
/// deserialisation error: shared by scenario and campaign files.
pub fn toml_error_parts(
    text: &str,
    e: serde_path_to_error::Error<toml::de::Error>,
) -> (String, String, String) {
    let path = e.path().to_string();
    let inner = e.into_inner();
    let msg = inner.message().to_string();
    // The value: quoted in the message, else the source text it spans.
    let spanned = inner
        .span()
        .and_then(|s| text.get(s))
        .map(|s| clip(s.trim(), MAX_ECHO))
        .filter(|s| !s.is_empty());
    let value = msg
        .split('`')
        .nth(1)
        .map(|s| clip(s, MAX_ECHO))
        .or(spanned)
        .unwrap_or_else(|| "?".into());
    let line = inner
        .span()
        .map(|s| {
            let (l, c) = line_column(text, s.start);
            format!(" (line {l}, column {c})")
        })
        .unwrap_or_default();
    let field = if path == "." {
        "(root)".into()
    } else {
        clip(&path, MAX_ECHO)
    };
    (
        field,
        value,
        format!("{}{line}", clip(msg.trim(), 4 * MAX_ECHO)),
    )
}

/// Parse TOML into the file format; errors carry the key path.
pub fn parse_toml(text: &str, file: &str) -> Result<ScenarioFile, ScenarioError> {
    // Syntax first, so that a syntax error is not reported as a field's.
    if let Err(e) = text.parse::<toml::Table>() {
        return Err(toml_syntax_error(text, file, &e));
    }
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let (field, value, reason) = toml_error_parts(text, e);
        ScenarioError {
            file: file.into(),
            field,
            value,
            reason,
        }
    })
}
