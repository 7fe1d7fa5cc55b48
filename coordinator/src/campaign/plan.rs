//! From a campaign file to the list of cases to run: overrides applied,
//! sweeps expanded, every scenario validated, events resolved to steps,
//! expectations resolved against the model. Nothing runs before all of it
//! is valid.

use super::events::{self, Event};
use super::expect::{self, Expectation};
use super::overrides;
use super::spec::{
    self, BackendName, CampaignError, CampaignFile, CaseSpec, CompareMetric, CompareOp,
    ProcessesSpec, SeedsSpec,
};
use crate::faults::{FaultEvent, FaultKind, FaultOp};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::Value;
use visync_core::scenario::ScenarioFile;
use visync_core::Model;

/// At most this many cases after expansion (a typo in a sweep should not
/// start a week of runs).
pub const MAX_CASES: usize = 10_000;

#[derive(Debug, Clone)]
pub struct Plan {
    pub name: String,
    pub description: String,
    pub file: String,
    pub cases: Vec<Case>,
    pub compares: Vec<Compare>,
}

/// One swept parameter of a case.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Short name for labels (`k_e`, `seed`).
    pub label: String,
    pub path: String,
    pub value: Value,
    /// Part of the case's name (of a zipped sweep: the first path, or every
    /// path when the first repeats a value).
    pub shown: bool,
}

#[derive(Debug, Clone)]
pub struct Case {
    /// `group` or `group[k_e=10,seed=3]`.
    pub name: String,
    /// The `[[cases]]` entry it comes from.
    pub group: String,
    pub description: String,
    pub params: Vec<Param>,
    /// Output directory relative to the campaign's.
    pub dir: PathBuf,
    pub scenario: PathBuf,
    /// The scenario with the case's overrides applied (TOML text), for
    /// backends that hand a scenario file to another process.
    pub scenario_toml: String,
    pub model: Model,
    pub backend: BackendName,
    pub processes: Option<Vec<Vec<usize>>>,
    /// Which bodies a process fault takes down together: `processes`, or
    /// `visync spawn`'s default layout (one process per body up to 16).
    pub layout: Vec<Vec<usize>>,
    pub events: Vec<Event>,
    pub expects: Vec<Expectation>,
    /// Recorded samples (`model.steps` when every step is recorded).
    pub samples: usize,
    pub figures: bool,
}

#[derive(Debug, Clone)]
pub struct Compare {
    pub name: String,
    pub left: usize,
    pub op: CompareOp,
    pub right: usize,
    pub metric: CompareMetric,
}

/// Read, parse and plan a campaign file.
pub fn load(path: &Path) -> anyhow::Result<Plan> {
    let file = path.display().to_string();
    let text = crate::input::read_text(path)
        .map_err(|e| CampaignError::new(&file, &e.field, &e.value, e.reason))?;
    let spec = spec::parse(&text, &file)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    Ok(plan(&spec, &file, dir)?)
}

fn toml_str(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Flatten a `set`/`matrix` table: dotted keys and nested tables both give paths.
fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, Value)>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Table(inner) => flatten(&path, inner, out),
            _ => out.push((path, v.clone())),
        }
    }
}

/// The scenario error's field (`bodies[2].gains.k_c`) written as an override path
/// would be, to say which override a validation error comes from.
fn scenario_field(path: &str) -> String {
    let mut s = String::new();
    let parts: Vec<&str> = path.split('.').collect();
    for (n, p) in parts.iter().enumerate() {
        match p.parse::<usize>() {
            Ok(k) if n == 1 && parts[0] == "bodies" => s.push_str(&format!("[{}]", k.max(1) - 1)),
            Ok(k) => s.push_str(&format!("[{k}]")),
            Err(_) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(p);
            }
        }
    }
    s
}

fn processes(
    file: &str,
    field: &str,
    p: &ProcessesSpec,
    n: usize,
) -> Result<Vec<Vec<usize>>, CampaignError> {
    match p {
        ProcessesSpec::Count(k) => {
            let k = *k as usize;
            if k == 0 || k > n {
                return Err(CampaignError::new(
                    file,
                    field,
                    k,
                    format!("between 1 and the number of bodies ({n})"),
                ));
            }
            // Bodies dealt round-robin: body i in process i mod k.
            Ok((0..k).map(|p| (p..n).step_by(k).collect()).collect())
        }
        ProcessesSpec::Groups(groups) => {
            let mut seen = vec![false; n];
            for g in groups {
                if g.is_empty() {
                    return Err(CampaignError::new(file, field, "[]", "empty process group"));
                }
                for &b in g {
                    if b == 0 || b as usize > n || seen[b as usize - 1] {
                        return Err(CampaignError::new(
                            file,
                            field,
                            b,
                            format!("each body id 1..{n} must appear in exactly one group"),
                        ));
                    }
                    seen[b as usize - 1] = true;
                }
            }
            if let Some(b) = seen.iter().position(|s| !s) {
                return Err(CampaignError::new(
                    file,
                    field,
                    format!("body {}", b + 1),
                    "is in no process group",
                ));
            }
            Ok(groups
                .iter()
                .map(|g| g.iter().map(|&b| b as usize - 1).collect())
                .collect())
        }
    }
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !s.starts_with('.')
}

/// Directory-safe form of a parameter label.
fn dir_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '=' | ',' | '+') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn plan(spec: &CampaignFile, file: &str, dir: &Path) -> Result<Plan, CampaignError> {
    let e = |field: &str, value: &dyn std::fmt::Display, reason: &str| {
        CampaignError::new(file, field, value, reason)
    };
    if !valid_name(&spec.name) {
        return Err(e(
            "name",
            &format!("{:?}", spec.name),
            "must be non-empty letters, digits, `_`, `-`, `.`",
        ));
    }
    if spec.cases.is_empty() {
        return Err(e("cases", &"[]", "a campaign needs at least one [[cases]]"));
    }
    if spec.samples == Some(0) {
        return Err(e("samples", &0, "must be at least 1"));
    }
    let mut scenarios: BTreeMap<PathBuf, Value> = BTreeMap::new();
    let mut cases = vec![];
    let mut groups: Vec<&str> = vec![];
    // Expanded name and output directory → origin: two cases must never
    // share a directory (their summaries would overwrite each other).
    let mut names: BTreeMap<String, String> = BTreeMap::new();
    let mut dirs: BTreeMap<PathBuf, String> = BTreeMap::new();
    for (ci, case) in spec.cases.iter().enumerate() {
        let cf = format!("cases[{ci}]");
        if !valid_name(&case.name) {
            return Err(e(
                &format!("{cf}.name"),
                &format!("{:?}", case.name),
                "must be non-empty letters, digits, `_`, `-`, `.` (it names a directory)",
            ));
        }
        if groups.contains(&case.name.as_str()) {
            return Err(e(&format!("{cf}.name"), &case.name, "duplicate case name"));
        }
        groups.push(&case.name);
        let expanded = expand_case(spec, case, &cf, file, dir, &mut scenarios)?;
        for (n, c) in expanded.iter().enumerate() {
            let origin = origin(&cf, n, c);
            let clash = match names.insert(c.name.clone(), origin.clone()) {
                Some(first) => Some((first, "name")),
                None => dirs
                    .insert(c.dir.clone(), origin.clone())
                    .map(|first| (first, "output directory")),
            };
            if let Some((first, what)) = clash {
                return Err(e(
                    &cf,
                    &c.name,
                    &format!(
                        "two cases have the same {what} ({}): {first} and {origin}; make the swept values distinct",
                        c.dir.display()
                    ),
                ));
            }
        }
        cases.extend(expanded);
        if cases.len() > MAX_CASES {
            return Err(e(
                &cf,
                &case.name,
                &format!("the campaign expands to more than {MAX_CASES} cases"),
            ));
        }
    }
    let mut compares = vec![];
    for (k, c) in spec.compare.iter().enumerate() {
        let f = format!("compare[{k}]");
        let find = |side: &str, name: &str| -> Result<usize, CampaignError> {
            if let Some(i) = cases.iter().position(|c| c.name == name) {
                return Ok(i);
            }
            let members: Vec<usize> = (0..cases.len())
                .filter(|&i| cases[i].group == name)
                .collect();
            if members.len() == 1 {
                return Ok(members[0]);
            }
            Err(e(
                &format!("{f}.{side}"),
                &name,
                if members.is_empty() {
                    "names no case"
                } else {
                    "names a swept case: give one expanded name, e.g. `case[k_e=10]`"
                },
            ))
        };
        let (left, right) = (find("left", &c.left)?, find("right", &c.right)?);
        let sha = c.metric == CompareMetric::FinalStateSha256;
        if sha && !matches!(c.op, CompareOp::Eq | CompareOp::Ne) {
            return Err(e(
                &format!("{f}.op"),
                &c.op.as_str(),
                "a fingerprint compares with `==` or `!=` only",
            ));
        }
        if matches!(
            c.metric,
            CompareMetric::MaxPositionSettleS | CompareMetric::MaxFinalPositionErrorM
        ) && (cases[left].model.law.is_attitude() || cases[right].model.law.is_attitude())
        {
            return Err(e(
                &format!("{f}.metric"),
                &c.metric.as_str(),
                "the attitude law has no position error",
            ));
        }
        compares.push(Compare {
            name: c.name.clone().unwrap_or_else(|| {
                format!(
                    "{} {} {} {}",
                    c.left,
                    c.metric.as_str(),
                    c.op.as_str(),
                    c.right
                )
            }),
            left,
            op: c.op,
            right,
            metric: c.metric,
        });
    }
    Ok(Plan {
        name: spec.name.clone(),
        description: spec.description.clone(),
        file: file.to_string(),
        cases,
        compares,
    })
}

/// Where an expanded case comes from: its `[[cases]]` entry, its index in
/// the expansion and every swept value (shown in the name or not).
fn origin(cf: &str, n: usize, c: &Case) -> String {
    if c.params.is_empty() {
        return cf.to_string();
    }
    let vals: Vec<String> = c
        .params
        .iter()
        .map(|p| format!("{} = {}", p.path, p.value))
        .collect();
    format!("{cf} case #{n} ({})", vals.join(", "))
}

fn expand_case(
    spec: &CampaignFile,
    case: &CaseSpec,
    cf: &str,
    file: &str,
    dir: &Path,
    scenarios: &mut BTreeMap<PathBuf, Value>,
) -> Result<Vec<Case>, CampaignError> {
    let e = |field: String, value: &dyn std::fmt::Display, reason: &str| {
        CampaignError::new(file, field, value, reason)
    };
    let (scen_rel, scen_field) = match (&case.scenario, &spec.scenario) {
        (Some(s), _) => (s, format!("{cf}.scenario")),
        (None, Some(s)) => (s, "scenario".to_string()),
        (None, None) => {
            return Err(e(
                format!("{cf}.scenario"),
                &"(missing)",
                "no scenario for this case and no campaign `scenario`",
            ))
        }
    };
    let scen_path = dir.join(scen_rel);
    if !scenarios.contains_key(&scen_path) {
        let text = crate::input::read_text(&scen_path).map_err(|err| {
            let why = if err.field == "(file)" {
                format!("{}: {}", scen_path.display(), err.reason)
            } else {
                err.to_string()
            };
            e(scen_field.clone(), scen_rel, &why)
        })?;
        let v: Value = toml::from_str(&text).map_err(|err| {
            let label = scen_path.display().to_string();
            let se = visync_core::scenario::toml_syntax_error(&text, &label, &err);
            e(scen_field.clone(), scen_rel, &se.to_string())
        })?;
        scenarios.insert(scen_path.clone(), v);
    }
    let base = &scenarios[&scen_path];
    let backend = case.backend.or(spec.backend).unwrap_or(BackendName::Inproc);
    let agents = backend == BackendName::Agents;
    // The campaign's `processes` is the default of its `agents` cases only;
    // an `inproc` case may give its own, to group the bodies its process
    // faults take down together (the twin of an `agents` case).
    let (procs, procs_field) = match (&case.processes, &spec.processes) {
        (Some(p), _) => (Some(p), format!("{cf}.processes")),
        (None, Some(p)) if agents => (Some(p), "processes".into()),
        _ => (None, String::new()),
    };
    if procs.is_some() && !agents && backend != BackendName::Inproc {
        return Err(e(
            procs_field,
            &backend.as_str(),
            "`processes` applies to the `agents` and `inproc` backends only",
        ));
    }

    // Fixed overrides: the campaign's, then the case's.
    let mut fixed = vec![];
    for (origin, t) in [
        ("set", &spec.set),
        (&format!("{cf}.set") as &str, &case.set),
    ] {
        let mut flat = vec![];
        flatten("", t, &mut flat);
        fixed.extend(
            flat.into_iter()
                .map(|(p, v)| (format!("{origin}.\"{p}\""), p, v)),
        );
    }
    // Sweeps: matrix entries (one dimension each), the zipped entries (one
    // dimension together), then seeds. `dims[k]` is entry k's dimension.
    let mut sweep: Vec<(String, String, Vec<Value>)> = vec![];
    let mut dims: Vec<usize> = vec![];
    for (table, zipped) in [(&case.matrix, false), (&case.zip, true)] {
        let mut flat = vec![];
        flatten("", table, &mut flat);
        let dim = dims.iter().max().map_or(0, |d| d + 1);
        for (n, (p, v)) in flat.into_iter().enumerate() {
            let f = format!("{cf}.{}.\"{p}\"", if zipped { "zip" } else { "matrix" });
            match v {
                Value::Array(a) if !a.is_empty() => {
                    if zipped && n > 0 && a.len() != sweep.last().map_or(0, |s| s.2.len()) {
                        return Err(e(
                            f,
                            &format!("{} values", a.len()),
                            &format!(
                                "zipped sweeps advance together: every list needs {} values",
                                sweep.last().map_or(0, |s| s.2.len())
                            ),
                        ));
                    }
                    sweep.push((f, p, a));
                    dims.push(if zipped { dim } else { dim + n });
                }
                other => {
                    return Err(e(
                        f,
                        &other,
                        "a sweep is a non-empty list of values for the path",
                    ))
                }
            }
        }
    }
    if let Some(seeds) = &case.seeds {
        let f = format!("{cf}.seeds");
        let list: Vec<u64> = match seeds {
            SeedsSpec::Count(0) => return Err(e(f, &0, "at least one seed")),
            // Checked before collecting: `seeds = 4294967296` must be refused,
            // not allocated.
            SeedsSpec::Count(n) if *n > MAX_CASES as u64 => {
                return Err(e(
                    f,
                    n,
                    &format!("at most {MAX_CASES} seeds (the campaign's case limit)"),
                ))
            }
            SeedsSpec::Count(n) => (0..*n).collect(),
            SeedsSpec::List(l) if l.is_empty() => return Err(e(f, &"[]", "at least one seed")),
            SeedsSpec::List(l) => l.clone(),
        };
        let vals = list
            .into_iter()
            .map(|s| Value::Integer(s.min(i64::MAX as u64) as i64))
            .collect();
        sweep.push((f, "noise.seed".into(), vals));
        dims.push(dims.iter().max().map_or(0, |d| d + 1));
    }
    for (k, (f, p, _)) in sweep.iter().enumerate() {
        if sweep[..k].iter().any(|(_, q, _)| q == p) {
            return Err(e(f.clone(), p, "swept twice (matrix, zip or seeds)"));
        }
        if let Some((g, _, _)) = fixed.iter().find(|(_, q, _)| q == p) {
            return Err(e(
                f.clone(),
                p,
                &format!("is also fixed by {g}: sweep it or set it, not both"),
            ));
        }
    }
    // A zipped dimension is labelled by its first path only, unless that
    // path repeats a value (seeds zipped with a noise level): then every
    // path of the dimension is part of the name, so names stay unique.
    let repeats = |k: usize| {
        let vals: Vec<String> = sweep[k].2.iter().map(toml_str).collect();
        (1..vals.len()).any(|i| vals[..i].contains(&vals[i]))
    };
    let mut shown: Vec<bool> = vec![true; sweep.len()];
    let mut first = 0;
    for k in 1..sweep.len() {
        if dims[k] != dims[k - 1] {
            first = k;
        } else {
            shown[k] = repeats(first);
        }
    }
    let labels = labels(&sweep, &shown);
    let n_dims = dims.iter().max().map_or(0, |d| d + 1);
    let mut dim_len = vec![1usize; n_dims];
    for (k, &d) in dims.iter().enumerate() {
        dim_len[d] = sweep[k].2.len();
    }
    let total = dim_len.iter().try_fold(1usize, |acc, &l| {
        acc.checked_mul(l).filter(|t| *t <= MAX_CASES)
    });
    let Some(total) = total else {
        return Err(e(
            format!("{cf}.matrix"),
            &dim_len
                .iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
                .join(" × "),
            &format!("a sweep of more than {MAX_CASES} cases"),
        ));
    };

    let mut out = vec![];
    for n in 0..total {
        // Mixed-radix digits of n: the cartesian product, last dimension fastest.
        let mut rem = n;
        let mut picks = vec![0; n_dims];
        for d in (0..n_dims).rev() {
            picks[d] = rem % dim_len[d];
            rem /= dim_len[d];
        }
        let params: Vec<Param> = sweep
            .iter()
            .enumerate()
            .map(|(k, (_, p, vals))| Param {
                label: labels[k].clone(),
                path: p.clone(),
                value: vals[picks[dims[k]]].clone(),
                shown: shown[k],
            })
            .collect();
        let mut tree = base.clone();
        let mut applied: Vec<(String, String, Value)> = fixed.clone();
        applied.extend(
            sweep
                .iter()
                .zip(&params)
                .map(|((f, _, _), prm)| (f.clone(), prm.path.clone(), prm.value.clone())),
        );
        for (f, p, v) in &applied {
            overrides::set(&mut tree, p, v.clone()).map_err(|r| e(f.clone(), v, &r))?;
        }
        let tag = params
            .iter()
            .filter(|p| p.shown)
            .map(|p| format!("{}={}", p.label, toml_str(&p.value)))
            .collect::<Vec<_>>()
            .join(",");
        let name = if params.is_empty() {
            case.name.clone()
        } else {
            format!("{}[{tag}]", case.name)
        };
        let scen_label = scen_path.display().to_string();
        let scenario_toml = toml::to_string(&tree).map_err(|err| {
            e(
                cf.to_string(),
                &name,
                &format!("cannot write the scenario: {err}"),
            )
        })?;
        let model = validate(tree, &scen_label).map_err(|se| {
            // Name the override the error comes from, when there is one.
            match applied
                .iter()
                .find(|(_, p, _)| se.field.starts_with(&scenario_field(p)))
            {
                Some((f, _, v)) => e(f.clone(), v, &format!("{name}: {se}")),
                None if applied.is_empty() => e(scen_field.clone(), scen_rel, &se.to_string()),
                None => e(cf.to_string(), &name, &se.to_string()),
            }
        })?;
        let mut evs = vec![];
        for (k, ev) in case.events.iter().enumerate() {
            let r = events::resolve(&model, ev, backend).map_err(|(f, v, r)| {
                let r = if params.is_empty() {
                    r
                } else {
                    format!("{name}: {r}")
                };
                e(format!("{cf}.events[{k}].{f}"), &v, &r)
            })?;
            evs.push(r);
        }
        let processes = match procs {
            Some(p) => Some(processes(file, &procs_field, p, model.bodies.len())?),
            None => None,
        };
        let layout = processes.clone().unwrap_or_else(|| {
            let index = |id: &u32| model.body_index(*id).unwrap_or(0);
            crate::layout::default_blocks(&model)
                .iter()
                .map(|g| g.iter().map(index).collect())
                .collect()
        });
        check_faults(&model, &evs, &layout, agents).map_err(|(k, v, r)| {
            let r = if params.is_empty() {
                r
            } else {
                format!("{name}: {r}")
            };
            e(format!("{cf}.events[{k}].kind"), &v, &r)
        })?;
        // Same step: file order (a stable sort).
        evs.sort_by_key(|ev| ev.step);
        let mut expects = vec![];
        let entries = spec
            .expect
            .iter()
            .enumerate()
            .map(|(k, x)| (format!("expect[{k}]"), x))
            .chain(
                case.expect
                    .iter()
                    .enumerate()
                    .map(|(k, x)| (format!("{cf}.expect[{k}]"), x)),
            );
        for (src, x) in entries {
            let r = expect::resolve(&model, x, &src)
                .map_err(|(f, v, r)| e(format!("{src}.{f}"), &v, &r))?;
            expects.push(r);
        }
        let samples = if spec.record_every_step {
            model.steps.min(usize::MAX as u64) as usize
        } else {
            spec.samples.unwrap_or(1000)
        };
        let dir = if params.is_empty() {
            PathBuf::from(&case.name)
        } else {
            PathBuf::from(&case.name).join(dir_safe(&tag))
        };
        out.push(Case {
            name,
            group: case.name.clone(),
            description: case.description.clone(),
            params,
            dir,
            scenario: scen_path.clone(),
            scenario_toml,
            model,
            backend,
            processes,
            layout,
            events: evs,
            expects,
            samples,
            figures: spec.figures,
        });
    }
    Ok(out)
}

/// Check a case's process faults (events in file order) over its process
/// layout; `Err((event index, kind, reason))`. An unannounced crash (a
/// kill without a restart) has no in-process twin: the run aborts.
fn check_faults(
    model: &Model,
    evs: &[Event],
    layout: &[Vec<usize>],
    agents: bool,
) -> Result<(), (usize, String, String)> {
    let faults: Vec<(usize, FaultEvent)> = evs
        .iter()
        .enumerate()
        .filter_map(|(k, ev)| {
            let (id, op) = ev.action.fault()?;
            let body = model.body_index(id)?;
            Some((
                k,
                FaultEvent {
                    step: ev.step,
                    body,
                    op,
                },
            ))
        })
        .collect();
    let list: Vec<FaultEvent> = faults.iter().map(|(_, f)| *f).collect();
    let paired = crate::faults::pair(&list, layout).map_err(|err| {
        let (k, f) = faults[err.event];
        (k, f.op.name().to_string(), err.reason)
    })?;
    if !agents {
        if let Some(c) = paired.iter().find(|f| f.kind == FaultKind::Crash) {
            let (k, f) = faults
                .iter()
                .find(|(_, f)| {
                    f.op == FaultOp::Kill && f.step == c.from && layout[c.process].contains(&f.body)
                })
                .copied()
                .expect("a crash comes from a kill");
            return Err((
                k,
                f.op.name().to_string(),
                "a kill_agent without a later restart_agent is an unannounced crash (the run aborts): `agents` backend only".into(),
            ));
        }
    }
    Ok(())
}

/// Short labels: the last path segment, unless two swept paths share it.
fn labels(sweep: &[(String, String, Vec<Value>)], shown: &[bool]) -> Vec<String> {
    let last = |p: &str| {
        if p == "noise.seed" {
            "seed".to_string()
        } else {
            p.rsplit('.').next().unwrap_or(p).to_string()
        }
    };
    sweep
        .iter()
        .map(|(_, p, _)| {
            let l = last(p);
            let same = sweep
                .iter()
                .zip(shown)
                .filter(|((_, q, _), s)| **s && last(q) == l)
                .count();
            if same > 1 {
                p.clone()
            } else {
                l
            }
        })
        .collect()
}

/// Validate a scenario value tree exactly like a scenario file.
fn validate(tree: Value, file: &str) -> Result<Model, visync_core::ScenarioError> {
    let sf: ScenarioFile = serde_path_to_error::deserialize(tree).map_err(|err| {
        let path = err.path().to_string();
        let msg = err.into_inner().message().to_string();
        let value = msg
            .split('`')
            .nth(1)
            .map(|s| s.to_string())
            .unwrap_or_else(|| "?".into());
        use visync_core::scenario::{clip, MAX_ECHO};
        visync_core::ScenarioError {
            file: file.into(),
            field: if path == "." {
                "(root)".into()
            } else {
                clip(&path, MAX_ECHO)
            },
            value: clip(&value, MAX_ECHO),
            reason: clip(msg.trim(), 4 * MAX_ECHO),
        }
    })?;
    sf.validate(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_paths_map_to_scenario_fields() {
        assert_eq!(scenario_field("bodies.3.gains.k_c"), "bodies[2].gains.k_c");
        assert_eq!(scenario_field("edges.0.d.1"), "edges[0].d[1]");
        assert_eq!(scenario_field("noise.pixel_std"), "noise.pixel_std");
    }
}
