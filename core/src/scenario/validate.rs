//! Validation of a [`ScenarioFile`] into a [`Model`]: every error names
//! the file, the field and the value.

use super::*;
use crate::camera::{Camera, CameraModel, Mirror, DEFAULT_RIM_RADIUS};
use crate::dynamics::Dynamics;
use crate::features::{FeaturePoints, MAX_FEATURES};
use crate::law::{Gains, LawKind};
use crate::motion::{Harmonic, MotionProfile, Segment, Signal};
use crate::potentials::Avoidance;
use crate::se3::{Pose, Vec3, Vec6};
use crate::velocity_observer::{Frequencies, MAX_FREQUENCIES};
use std::fmt;

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(
        &self,
        field: impl Into<String>,
        value: impl fmt::Display,
        reason: impl Into<String>,
    ) -> ScenarioError {
        ScenarioError {
            file: self.file.into(),
            field: clip(&field.into(), MAX_ECHO),
            value: clip(&value.to_string(), MAX_ECHO),
            reason: reason.into(),
        }
    }

    /// A finite number of magnitude at most [`MAX_MAGNITUDE`].
    fn finite(&self, field: &str, x: f64) -> Result<f64, ScenarioError> {
        if !x.is_finite() {
            Err(self.err(field, num(x), "must be a finite number"))
        } else if x.abs() > MAX_MAGNITUDE {
            Err(self.err(
                field,
                num(x),
                format!("magnitude above the supported {MAX_MAGNITUDE:e}"),
            ))
        } else {
            Ok(x)
        }
    }

    /// A number in [[`MIN_POSITIVE`], [`MAX_MAGNITUDE`]].
    fn positive(&self, field: &str, x: f64) -> Result<f64, ScenarioError> {
        self.finite(field, x)?;
        if x <= 0.0 {
            Err(self.err(field, num(x), "must be positive"))
        } else if x < MIN_POSITIVE {
            Err(self.err(
                field,
                num(x),
                format!("below the supported {MIN_POSITIVE:e}"),
            ))
        } else {
            Ok(x)
        }
    }

    fn vec3(&self, field: &str, a: &[f64; 3]) -> Result<Vec3, ScenarioError> {
        for (k, x) in a.iter().enumerate() {
            self.finite(&format!("{field}[{k}]"), *x)?;
        }
        Ok(Vec3::new(a[0], a[1], a[2]))
    }
}

/// A number as the file could have written it (`1e308`, not 309 digits).
fn num(x: f64) -> String {
    let plain = format!("{x}");
    if plain.len() <= 24 {
        plain
    } else {
        format!("{x:e}")
    }
}

fn fmt_vec(a: &[f64]) -> String {
    let parts: Vec<String> = a.iter().map(|x| format!("{x}")).collect();
    format!("[{}]", parts.join(", "))
}

impl ScenarioFile {
    pub fn validate(&self, file: &str) -> Result<Model, ScenarioError> {
        let cx = Ctx { file };
        if self.name.trim().is_empty() {
            return Err(cx.err("name", "\"\"", "must not be empty"));
        }
        // The name is the default output directory `out/<name>/`: it must
        // not reach outside it.
        if !is_file_name(&self.name) {
            return Err(cx.err(
                "name",
                format!("{:?}", self.name),
                format!("must be a file name: letters, digits, `_`, `-`, `.`, not starting with `.`, at most {MAX_NAME_LEN} characters"),
            ));
        }
        let h = cx.positive("h", self.h)?;
        let duration = cx.positive("duration", self.duration)?;
        let steps_f = (duration / h).round();
        if !(1.0..=1e10).contains(&steps_f) {
            return Err(cx.err(
                "duration",
                duration,
                format!("gives {steps_f} steps of h = {h}; need 1..1e10"),
            ));
        }
        let law = self.law_kind(&cx)?;
        let metrics = MetricsConfig {
            position_threshold: cx.positive(
                "metrics.position_threshold",
                self.metrics.position_threshold,
            )?,
            rotation_threshold: cx
                .positive(
                    "metrics.rotation_threshold_deg",
                    self.metrics.rotation_threshold_deg,
                )?
                .to_radians(),
            divergence_bound: self.divergence_bound(&cx)?,
        };
        let pixel_std = cx.finite("noise.pixel_std", self.noise.pixel_std)?;
        if pixel_std < 0.0 {
            return Err(cx.err("noise.pixel_std", pixel_std, "must not be negative"));
        }

        if self.bodies.is_empty() {
            return Err(cx.err("bodies", "[]", "at least one body is required"));
        }
        for (field, n) in [("bodies", self.bodies.len()), ("edges", self.edges.len())] {
            if n > MAX_BODIES {
                return Err(cx.err(
                    field,
                    format!("{n} entries"),
                    format!("at most {MAX_BODIES}"),
                ));
            }
        }
        if self.leader.len() > MAX_SEGMENTS {
            return Err(cx.err(
                "leader",
                format!("{} segments", self.leader.len()),
                format!("at most {MAX_SEGMENTS}"),
            ));
        }
        self.check_defaults(&cx)?;
        let mut bodies = Vec::with_capacity(self.bodies.len());
        for (idx, b) in self.bodies.iter().enumerate() {
            bodies.push(self.body(&cx, idx, b)?);
        }
        let edges = self.edges_checked(&cx)?;
        if self.law.kind == LawName::RingAttitude {
            check_assumption_2(&cx, &bodies, &edges)?;
            let k = cx.positive(
                "law.k",
                self.law.k.ok_or_else(|| {
                    cx.err("law.k", "(missing)", "the ring law needs the common gain k")
                })?,
            )?;
            if let Some(idx) = self.bodies.iter().position(|b| b.gains.is_some()) {
                return Err(cx.err(
                    format!("bodies[{idx}].gains"),
                    "(set)",
                    "the ring law (5.11) uses the common gain law.k for every body",
                ));
            }
            if self.defaults.gains.is_some() {
                return Err(cx.err(
                    "defaults.gains",
                    "(set)",
                    "the ring law (5.11) uses the common gain law.k for every body",
                ));
            }
            for b in bodies.iter_mut() {
                b.gains = Some(Gains { k_c: k, k_e: k });
            }
        } else {
            check_assumption_1(&cx, &bodies, &edges)?;
        }
        self.check_dynamics(&cx, &law, &bodies)?;
        for (idx, b) in bodies.iter().enumerate() {
            if idx > 0 && b.gains.is_none() {
                return Err(cx.err(
                    format!("bodies[{idx}].gains"),
                    "(missing)",
                    format!(
                        "follower {} needs gains {{ k_c, k_e }} (or defaults.gains)",
                        b.id
                    ),
                ));
            }
        }
        let leader = self.leader_profile(&cx, &law)?;
        let law = match law {
            LawKind::VelocityObserver { k_v, .. } => {
                let (ws, field) = match &self.law.frequencies {
                    Some(ws) => (ws.clone(), "law.frequencies"),
                    None => (leader.frequencies(), "leader"),
                };
                let freqs = Frequencies::new(&ws).ok_or_else(|| {
                    cx.err(
                        field,
                        fmt_vec(&ws),
                        format!(
                            "the velocity model (5.1) needs at most {MAX_FREQUENCIES} positive, finite frequencies"
                        ),
                    )
                })?;
                LawKind::VelocityObserver { k_v, freqs }
            }
            other => other,
        };
        let avoidance = self.avoidance(&cx, &law)?;
        if let Some(Avoidance {
            chi_m: Some(chi_m), ..
        }) = avoidance
        {
            check_visibility_potential(&cx, &bodies, &edges, chi_m)?;
        }
        Ok(Model {
            name: self.name.clone(),
            description: self.description.clone(),
            h,
            steps: steps_f as u64,
            law,
            bodies,
            edges,
            leader,
            reconstruction: self.simulation.reconstruction,
            observer_start: self.simulation.observer_start,
            noise: Noise {
                pixel_std,
                seed: self.noise.seed,
            },
            planar: self.simulation.planar,
            metrics,
            avoidance,
        })
    }

    fn divergence_bound(&self, cx: &Ctx) -> Result<f64, ScenarioError> {
        let (f, b) = ("metrics.divergence_bound", self.metrics.divergence_bound);
        if !b.is_finite() {
            return Err(cx.err(f, num(b), "must be a finite number"));
        }
        if !(MIN_POSITIVE..=MAX_DIVERGENCE_BOUND).contains(&b) {
            return Err(cx.err(
                f,
                num(b),
                format!("must lie in [{MIN_POSITIVE:e}, {MAX_DIVERGENCE_BOUND:e}]"),
            ));
        }
        Ok(b)
    }

    /// `[defaults]` entries are checked whether or not a body uses them: a
    /// NaN gain hidden behind overrides is still a wrong file.
    fn check_defaults(&self, cx: &Ctx) -> Result<(), ScenarioError> {
        let d = &self.defaults;
        if let Some(c) = &d.camera {
            camera(cx, "defaults.camera", c)?;
        }
        if let Some(p) = &d.features {
            feature_points(cx, "defaults.features", p)?;
        }
        if let Some(g) = &d.gains {
            gains(cx, "defaults.gains", g)?;
        }
        if let Some(dy) = &d.dynamics {
            dynamics(cx, "defaults.dynamics", dy)?;
        }
        Ok(())
    }

    fn avoidance(&self, cx: &Ctx, law: &LawKind) -> Result<Option<Avoidance>, ScenarioError> {
        let Some(a) = &self.law.avoidance else {
            return Ok(None);
        };
        if !matches!(law, LawKind::Pose { .. } | LawKind::DynamicPose { .. }) {
            return Err(cx.err(
                "law.avoidance",
                "(set)",
                "collision avoidance / visibility maintenance (5.22) applies to the pose laws",
            ));
        }
        let r_c = cx.positive("law.avoidance.r_c", a.r_c)?;
        let big = cx.positive("law.avoidance.R_c", a.big_r_c)?;
        if big <= r_c {
            return Err(cx.err("law.avoidance.R_c", big, format!("must exceed r_c = {r_c}")));
        }
        let (chi_m, chi_big_m) = match (a.chi_m_deg, a.chi_big_m_deg) {
            (None, None) => (None, std::f64::consts::FRAC_PI_2),
            (Some(m), Some(big_m)) => {
                let m = cx.positive("law.avoidance.chi_m_deg", m)?;
                let big_m = cx.positive("law.avoidance.chi_M_deg", big_m)?;
                if big_m <= m || big_m >= 180.0 {
                    return Err(cx.err(
                        "law.avoidance.chi_M_deg",
                        big_m,
                        format!("must lie in (chi_m_deg = {m}, 180)"),
                    ));
                }
                (Some(m.to_radians()), big_m.to_radians())
            }
            (Some(m), None) => {
                return Err(cx.err(
                    "law.avoidance.chi_M_deg",
                    "(missing)",
                    format!("chi_m_deg = {m} needs the maximum view angle chi_M_deg"),
                ))
            }
            (None, Some(big_m)) => {
                return Err(cx.err(
                    "law.avoidance.chi_m_deg",
                    "(missing)",
                    format!("chi_M_deg = {big_m} needs chi_m_deg"),
                ))
            }
        };
        let gain = cx.positive("law.avoidance.gain", a.gain.unwrap_or(1.0))?;
        Ok(Some(Avoidance {
            r_c,
            big_r_c: big,
            chi_m,
            chi_big_m,
            gain,
        }))
    }

    fn check_dynamics(
        &self,
        cx: &Ctx,
        law: &LawKind,
        bodies: &[BodyModel],
    ) -> Result<(), ScenarioError> {
        for (idx, b) in bodies.iter().enumerate() {
            let f = format!("bodies[{idx}].dynamics");
            match (law.is_dynamic(), idx, b.dynamics.is_some()) {
                (true, 0, true) => {
                    return Err(cx.err(
                        f,
                        "(set)",
                        "the leader follows its velocity profile kinematically; only followers have dynamics",
                    ))
                }
                (true, i, false) if i > 0 => {
                    return Err(cx.err(
                        f,
                        "(missing)",
                        format!(
                            "dynamic_pose follower {} needs dynamics {{ mass, inertia }} (or defaults.dynamics)",
                            b.id
                        ),
                    ))
                }
                (false, _, true) if self.bodies[idx].dynamics.is_some() => {
                    return Err(cx.err(
                        f,
                        "(set)",
                        format!("only the dynamic_pose law uses dynamics (law.kind = {})", law.name()),
                    ))
                }
                _ => {}
            }
        }
        Ok(())
    }

    fn law_kind(&self, cx: &Ctx) -> Result<LawKind, ScenarioError> {
        let misplaced = [
            (
                "law.k_v",
                self.law.k_v.is_some(),
                self.law.kind == LawName::VelocityObserver,
            ),
            (
                "law.frequencies",
                self.law.frequencies.is_some(),
                self.law.kind == LawName::VelocityObserver,
            ),
            (
                "law.k",
                self.law.k.is_some(),
                self.law.kind == LawName::RingAttitude,
            ),
            (
                "law.k_a",
                self.law.k_a.is_some(),
                self.law.kind == LawName::DynamicPose,
            ),
        ];
        if let Some((field, _, _)) = misplaced.iter().find(|(_, set, ok)| *set && !*ok) {
            return Err(cx.err(
                *field,
                "(set)",
                format!("not a parameter of the {:?} law", self.law.kind).to_lowercase(),
            ));
        }
        match self.law.kind {
            LawName::Attitude => {
                if let Some(v_d) = self.law.v_d {
                    return Err(cx.err(
                        "law.v_d",
                        fmt_vec(&v_d),
                        "the attitude law takes `v`, not `v_d`",
                    ));
                }
                let v = self.law.v.ok_or_else(|| {
                    cx.err(
                        "law.v",
                        "(missing)",
                        "the attitude law needs the common linear velocity v",
                    )
                })?;
                Ok(LawKind::Attitude {
                    v: cx.vec3("law.v", &v)?,
                })
            }
            LawName::Pose | LawName::DynamicPose => {
                if let Some(v) = self.law.v {
                    return Err(cx.err("law.v", fmt_vec(&v), "the pose law takes `v_d`, not `v`"));
                }
                let v = self.law.v_d.unwrap_or([0.0; 6]);
                for (k, x) in v.iter().enumerate() {
                    cx.finite(&format!("law.v_d[{k}]"), *x)?;
                }
                let v_d = Vec6::from_column_slice(&v);
                if self.law.kind == LawName::DynamicPose {
                    let k_a = self.law.k_a.ok_or_else(|| {
                        cx.err(
                            "law.k_a",
                            "(missing)",
                            "the dynamic law needs the velocity-error gain k_a (5.16)",
                        )
                    })?;
                    return Ok(LawKind::DynamicPose {
                        v_d,
                        feedforward: self.law.feedforward,
                        k_a: cx.positive("law.k_a", k_a)?,
                    });
                }
                Ok(LawKind::Pose {
                    v_d,
                    feedforward: self.law.feedforward,
                })
            }
            LawName::VelocityObserver => {
                if let Some(v) = self.law.v {
                    return Err(cx.err(
                        "law.v",
                        fmt_vec(&v),
                        "the velocity observer law estimates v; give the leader's motion as `leader` segments",
                    ));
                }
                if self.leader.is_empty() {
                    return Err(cx.err(
                        "leader",
                        "[]",
                        "the velocity_observer law needs the leader's velocity as `leader` segments",
                    ));
                }
                let k_v = self.law.k_v.ok_or_else(|| {
                    cx.err(
                        "law.k_v",
                        "(missing)",
                        "the velocity observer needs its gain k_v",
                    )
                })?;
                Ok(LawKind::VelocityObserver {
                    k_v: cx.positive("law.k_v", k_v)?,
                    // Filled in once the leader profile is known.
                    freqs: Frequencies::new(&[]).expect("empty is valid"),
                })
            }
            LawName::RingAttitude => {
                let v = self.law.v.ok_or_else(|| {
                    cx.err(
                        "law.v",
                        "(missing)",
                        "the ring law needs the common linear velocity v",
                    )
                })?;
                Ok(LawKind::RingAttitude {
                    v: cx.vec3("law.v", &v)?,
                })
            }
        }
    }

    fn body(&self, cx: &Ctx, idx: usize, b: &BodySpec) -> Result<BodyModel, ScenarioError> {
        let f = format!("bodies[{idx}]");
        if b.id as usize != idx + 1 {
            return Err(cx.err(
                format!("{f}.id"),
                b.id,
                format!(
                    "bodies are numbered 1..n in file order; expected {}",
                    idx + 1
                ),
            ));
        }
        let p = cx.vec3(&format!("{f}.position"), &b.position)?;
        let r = cx.vec3(&format!("{f}.rotation"), &b.rotation)?;
        let (cam_spec, cam_field) = match (&b.camera, &self.defaults.camera) {
            (Some(c), _) => (c, format!("{f}.camera")),
            (None, Some(c)) => (c, "defaults.camera".to_string()),
            (None, None) => {
                return Err(cx.err(
                    format!("{f}.camera"),
                    "(missing)",
                    "no camera and no defaults.camera",
                ))
            }
        };
        let camera = camera(cx, &cam_field, cam_spec)?;
        let (pts, pts_field) = match (&b.features, &self.defaults.features) {
            (Some(p), _) => (p, format!("{f}.features")),
            (None, Some(p)) => (p, "defaults.features".to_string()),
            (None, None) => {
                return Err(cx.err(
                    format!("{f}.features"),
                    "(missing)",
                    "no feature points and no defaults.features",
                ))
            }
        };
        let points = feature_points(cx, &pts_field, pts)?;
        let gains = match (&b.gains, &self.defaults.gains) {
            (Some(g), _) => Some(gains(cx, &format!("{f}.gains"), g)?),
            (None, Some(g)) if idx > 0 => Some(gains(cx, "defaults.gains", g)?),
            _ => None,
        };
        let dynamics = match (&b.dynamics, &self.defaults.dynamics) {
            (Some(d), _) => Some(dynamics(cx, &format!("{f}.dynamics"), d)?),
            (None, Some(d)) if idx > 0 => Some(dynamics(cx, "defaults.dynamics", d)?),
            _ => None,
        };
        Ok(BodyModel {
            id: b.id,
            initial: Pose::from_position_rotvec(p, r),
            camera,
            points,
            gains,
            dynamics,
        })
    }

    fn edges_checked(&self, cx: &Ctx) -> Result<Vec<EdgeModel>, ScenarioError> {
        let n = self.bodies.len() as u32;
        let mut out: Vec<(usize, EdgeModel)> = vec![];
        // (observer, target) → file index: duplicates in O(E log E), not O(E²).
        let mut seen = std::collections::BTreeMap::new();
        for (k, e) in self.edges.iter().enumerate() {
            let f = format!("edges[{k}]");
            for (name, id) in [("observer", e.observer), ("target", e.target)] {
                if id == 0 || id > n {
                    return Err(cx.err(
                        format!("{f}.{name}"),
                        id,
                        format!("unknown body id (bodies are 1..{n})"),
                    ));
                }
            }
            if e.observer == e.target {
                return Err(cx.err(
                    format!("{f}.target"),
                    e.target,
                    "self-loop: a body cannot observe itself",
                ));
            }
            if let Some(j) = seen.insert((e.observer, e.target), k) {
                return Err(cx.err(
                    f.clone(),
                    format!("{} sees {}", e.observer, e.target),
                    format!("duplicate of edges[{j}]"),
                ));
            }
            let bias = cx.vec3(&format!("{f}.d"), &e.d)?;
            out.push((
                k,
                EdgeModel {
                    observer: e.observer as usize - 1,
                    target: e.target as usize - 1,
                    bias,
                },
            ));
        }
        out.sort_by_key(|(k, e)| (e.observer, *k));
        Ok(out.into_iter().map(|(_, e)| e).collect())
    }

    fn leader_profile(&self, cx: &Ctx, law: &LawKind) -> Result<MotionProfile, ScenarioError> {
        if self.leader.is_empty() {
            return Ok(match law {
                LawKind::Attitude { v } => {
                    MotionProfile::constant(Vec6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0))
                }
                LawKind::Pose { v_d, .. } | LawKind::DynamicPose { v_d, .. } => {
                    MotionProfile::constant(*v_d)
                }
                LawKind::RingAttitude { v } => {
                    MotionProfile::constant(Vec6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0))
                }
                LawKind::VelocityObserver { .. } => MotionProfile::default(),
            });
        }
        let mut segments = vec![];
        let mut last = f64::NEG_INFINITY;
        for (s, seg) in self.leader.iter().enumerate() {
            let f = format!("leader[{s}]");
            let start = cx.finite(&format!("{f}.start"), seg.start)?;
            if start <= last {
                return Err(cx.err(format!("{f}.start"), start, "segment starts must increase"));
            }
            last = start;
            let mut comps: Vec<Signal> = vec![];
            for (k, c) in seg.velocity.iter().enumerate() {
                let cf = format!("{f}.velocity[{k}]");
                comps.push(match c {
                    ComponentSpec::Constant(x) => Signal::constant(cx.finite(&cf, *x)?),
                    ComponentSpec::Expr(e) => {
                        if e.sin.len() + e.cos.len() > MAX_TERMS {
                            return Err(cx.err(
                                cf,
                                format!("{} terms", e.sin.len() + e.cos.len()),
                                format!("at most {MAX_TERMS} sin and cos terms"),
                            ));
                        }
                        let mut terms = vec![];
                        for (t, [a, w]) in e.sin.iter().enumerate() {
                            cx.finite(&format!("{cf}.sin[{t}][0]"), *a)?;
                            cx.finite(&format!("{cf}.sin[{t}][1]"), *w)?;
                            terms.push(Harmonic {
                                a: *a,
                                b: 0.0,
                                w: *w,
                            });
                        }
                        for (t, [b, w]) in e.cos.iter().enumerate() {
                            cx.finite(&format!("{cf}.cos[{t}][0]"), *b)?;
                            cx.finite(&format!("{cf}.cos[{t}][1]"), *w)?;
                            terms.push(Harmonic {
                                a: 0.0,
                                b: *b,
                                w: *w,
                            });
                        }
                        Signal {
                            c: cx.finite(&format!("{cf}.c"), e.c)?,
                            terms,
                        }
                    }
                });
            }
            let velocity: [Signal; 6] = comps.try_into().expect("six components by type");
            segments.push(Segment { start, velocity });
        }
        Ok(MotionProfile { segments })
    }
}

fn camera(cx: &Ctx, f: &str, c: &CameraSpec) -> Result<Camera, ScenarioError> {
    let model = match c.model {
        CameraKind::Pinhole => {
            for (name, v) in [("a", c.a), ("b", c.b)] {
                if let Some(v) = v {
                    return Err(cx.err(
                        format!("{f}.{name}"),
                        v,
                        "only the panoramic model has mirror parameters",
                    ));
                }
            }
            CameraModel::Pinhole {
                lambda: cx.positive(&format!("{f}.lambda"), c.lambda.unwrap_or(1.0))?,
            }
        }
        CameraKind::Panoramic => CameraModel::Panoramic {
            lambda: cx.positive(&format!("{f}.lambda"), c.lambda.unwrap_or(400.0))?,
            a: cx.positive(&format!("{f}.a"), c.a.unwrap_or(0.0281))?,
            b: cx.positive(&format!("{f}.b"), c.b.unwrap_or(0.0234))?,
        },
    };
    let mount = Pose::from_position_rotvec(
        cx.vec3(&format!("{f}.mount.position"), &c.mount.position)?,
        cx.vec3(&format!("{f}.mount.rotation"), &c.mount.rotation)?,
    );
    let fov_half_angle = match c.fov_deg {
        None => None,
        Some(v) => {
            let v = cx.positive(&format!("{f}.fov_deg"), v)?;
            if v > 360.0 {
                return Err(cx.err(format!("{f}.fov_deg"), v, "a view angle is at most 360°"));
            }
            Some(v.to_radians() / 2.0)
        }
    };
    if let Some(v) = c.mirror_cone {
        return Err(cx.err(
            format!("{f}.mirror_cone"),
            v,
            "replaced by `mirror = \"physical\"` (the default: only what the real mirror reflects) or `mirror = \"unbounded\"` ((2.8) wherever it is defined)",
        ));
    }
    let mirror = match (c.model, c.mirror, c.rim_radius) {
        (CameraKind::Pinhole, Some(m), _) => {
            return Err(cx.err(
                format!("{f}.mirror"),
                format!("{m:?}").to_lowercase(),
                "only the panoramic model has a mirror",
            ))
        }
        (CameraKind::Pinhole, None, Some(r)) => {
            return Err(cx.err(
                format!("{f}.rim_radius"),
                r,
                "only the panoramic model has a mirror rim",
            ))
        }
        (_, Some(MirrorKind::Unbounded), Some(r)) => {
            return Err(cx.err(
                format!("{f}.rim_radius"),
                r,
                "an unbounded mirror has no rim (use mirror = \"physical\")",
            ))
        }
        (_, Some(MirrorKind::Unbounded), None) => Mirror::Unbounded,
        (_, _, r) => Mirror::Physical {
            rim_radius: cx.positive(&format!("{f}.rim_radius"), r.unwrap_or(DEFAULT_RIM_RADIUS))?,
        },
    };
    Ok(Camera {
        model,
        mount,
        fov_half_angle,
        mirror,
    })
}

/// (5.21) drives the target towards the sensor z axis, where it leaves the
/// law alone (χ < χ_m). For a physical panoramic mirror that axis is the
/// mirror axis: the upward blind cone (c < 0 in (2.8)) and everything above
/// the rim's elevation are never imaged (docs/camera.md), so a potential
/// whose resting cone holds no imaged direction would steer the target out
/// of sight: refused.
fn check_visibility_potential(
    cx: &Ctx,
    bodies: &[BodyModel],
    edges: &[EdgeModel],
    chi_m: f64,
) -> Result<(), ScenarioError> {
    for e in edges {
        let cam = &bodies[e.observer].camera;
        let Mirror::Physical { rim_radius } = cam.mirror else {
            continue;
        };
        let Some(elev) = cam.model.rim_elevation(rim_radius) else {
            continue;
        };
        let closest = std::f64::consts::FRAC_PI_2 - elev;
        if chi_m <= closest {
            let CameraModel::Panoramic { a, b, .. } = cam.model else {
                continue;
            };
            return Err(cx.err(
                "law.avoidance.chi_m_deg",
                chi_m.to_degrees(),
                format!(
                    "the visibility potential (5.21) steers body {}'s target to within chi_m of its camera's z axis, the mirror axis of a panoramic camera; its physical mirror images no direction within {:.1}° of that axis (the upward blind cone, c < 0 in (2.8), spans {:.1}°; the rim at {rim_radius} m sees up to {:.1}° above the horizon)",
                    bodies[e.observer].id,
                    closest.to_degrees(),
                    (b / a).atan().to_degrees(),
                    elev.to_degrees()
                ),
            ));
        }
    }
    Ok(())
}

fn feature_points(cx: &Ctx, f: &str, pts: &[[f64; 3]]) -> Result<FeaturePoints, ScenarioError> {
    if pts.len() < 4 {
        return Err(cx.err(
            f,
            format!("{} points", pts.len()),
            "at least 4 feature points are needed (s ≥ 4)",
        ));
    }
    if pts.len() > MAX_FEATURES {
        return Err(cx.err(
            f,
            format!("{} points", pts.len()),
            format!("at most {MAX_FEATURES} feature points"),
        ));
    }
    let mut v = vec![];
    for (k, p) in pts.iter().enumerate() {
        v.push(cx.vec3(&format!("{f}[{k}]"), p)?);
    }
    for a in 0..v.len() {
        for b in 0..a {
            if (v[a] - v[b]).norm() < 1e-9 {
                return Err(cx.err(
                    format!("{f}[{a}]"),
                    fmt_vec(&pts[a]),
                    format!("duplicates {f}[{b}]"),
                ));
            }
        }
    }
    // Collinear points leave the rotation about their line unobservable.
    let c = v.iter().fold(Vec3::zeros(), |s, p| s + p) / v.len() as f64;
    let m = v.iter().fold(nalgebra::Matrix3::zeros(), |s, p| {
        s + (p - c) * (p - c).transpose()
    });
    let Some(sv) = crate::se3::symmetric_eigenvalues(m) else {
        return Err(cx.err(
            f,
            format!("{} points", pts.len()),
            "their spread cannot be computed (out of range)",
        ));
    };
    let mut ev: Vec<f64> = sv.iter().copied().collect();
    ev.sort_by(|a, b| b.partial_cmp(a).unwrap_or(std::cmp::Ordering::Equal));
    if ev[1] <= 1e-12 * ev[0].max(1e-300) {
        return Err(cx.err(
            f,
            format!("{} points", pts.len()),
            "degenerate: the feature points are collinear",
        ));
    }
    Ok(FeaturePoints::new(&v).expect("count checked"))
}

fn dynamics(cx: &Ctx, f: &str, d: &DynamicsSpec) -> Result<Dynamics, ScenarioError> {
    let mass = cx.positive(&format!("{f}.mass"), d.mass)?;
    let j = match &d.inertia {
        InertiaSpec::Diagonal(v) => {
            nalgebra::Matrix3::from_diagonal(&cx.vec3(&format!("{f}.inertia"), v)?)
        }
        InertiaSpec::Full(rows) => {
            let mut m = nalgebra::Matrix3::zeros();
            for (r, row) in rows.iter().enumerate() {
                for (c, x) in row.iter().enumerate() {
                    m[(r, c)] = cx.finite(&format!("{f}.inertia[{r}][{c}]"), *x)?;
                }
            }
            m
        }
    };
    let show = || {
        let rows: Vec<String> = (0..3)
            .map(|r| fmt_vec(&[j[(r, 0)], j[(r, 1)], j[(r, 2)]]))
            .collect();
        format!("[{}]", rows.join(", "))
    };
    if (j - j.transpose()).abs().max() > 1e-12 * j.abs().max().max(1.0) {
        return Err(cx.err(
            format!("{f}.inertia"),
            show(),
            "an inertia tensor is symmetric",
        ));
    }
    if crate::se3::symmetric_eigenvalues(j)
        .is_none_or(|ev| ev.iter().any(|e| *e <= 0.0 || e.is_nan()))
    {
        return Err(cx.err(
            format!("{f}.inertia"),
            show(),
            "an inertia tensor is positive definite",
        ));
    }
    Ok(Dynamics { mass, inertia: j })
}

fn gains(cx: &Ctx, f: &str, g: &GainsSpec) -> Result<Gains, ScenarioError> {
    Ok(Gains {
        k_c: cx.positive(&format!("{f}.k_c"), g.k_c)?,
        k_e: cx.positive(&format!("{f}.k_e"), g.k_e)?,
    })
}

/// Assumption 2 (ring): `N_1 = {n}`, `N_i = {i−1}`, n ≥ 2.
fn check_assumption_2(
    cx: &Ctx,
    bodies: &[BodyModel],
    edges: &[EdgeModel],
) -> Result<(), ScenarioError> {
    let n = bodies.len();
    if n < 2 {
        return Err(cx.err(
            "bodies",
            format!("{n} body"),
            "Assumption 2: a ring needs at least 2 bodies",
        ));
    }
    let expected = |i: usize| if i == 0 { n - 1 } else { i - 1 };
    let mut seen = vec![false; n];
    for e in edges {
        if e.target != expected(e.observer) {
            return Err(cx.err(
                "edges",
                format!("{} sees {}", e.observer + 1, e.target + 1),
                format!(
                    "Assumption 2 (ring): body {} must see exactly body {} (N_1 = {{n}}, N_i = {{i−1}})",
                    e.observer + 1,
                    expected(e.observer) + 1
                ),
            ));
        }
        seen[e.observer] = true;
    }
    if let Some(i) = seen.iter().position(|s| !s) {
        return Err(cx.err(
            "edges",
            format!("body {}", i + 1),
            format!(
                "Assumption 2 (ring): body {} sees no body; it must see body {}",
                i + 1,
                expected(i) + 1
            ),
        ));
    }
    Ok(())
}

/// Assumption 1 (leader-following): `N_1 = ∅`, `|N_i| = 1`, every body has a
/// path to body 1.
fn check_assumption_1(
    cx: &Ctx,
    bodies: &[BodyModel],
    edges: &[EdgeModel],
) -> Result<(), ScenarioError> {
    let n = bodies.len();
    let mut target = vec![None; n];
    for (k, e) in edges.iter().enumerate() {
        if e.observer == 0 {
            return Err(cx.err(
                "edges",
                format!("1 sees {}", e.target + 1),
                "Assumption 1: the leader (body 1) must not observe any body",
            ));
        }
        if target[e.observer].is_some() {
            return Err(cx.err(
                "edges",
                format!("{} sees {}", e.observer + 1, e.target + 1),
                format!("Assumption 1: body {} must see exactly one body (|N_i| = 1); edge {k} is its second", e.observer + 1),
            ));
        }
        target[e.observer] = Some(e.target);
    }
    for i in 1..n {
        let mut cur = i;
        for _ in 0..n {
            match target[cur] {
                Some(0) => break,
                Some(t) => cur = t,
                None => {
                    return Err(cx.err(
                        "edges",
                        format!("body {}", cur + 1),
                        format!(
                        "Assumption 1: body {} sees no body, so body {} has no path to the leader",
                        cur + 1,
                        i + 1
                    ),
                    ))
                }
            }
        }
        if target[cur] != Some(0) {
            return Err(cx.err(
                "edges",
                format!("body {}", i + 1),
                format!(
                    "Assumption 1: body {} is on a visibility cycle without the leader",
                    i + 1
                ),
            ));
        }
    }
    Ok(())
}
