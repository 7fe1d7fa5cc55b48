//! Property-based fuzzing of the FMI 2.0 API: random call sequences (legal
//! and illegal, with hostile arguments, freed and made-up handles, bit-
//! flipped serialised states) against a reference model of the standard's
//! state machine. Properties: every call returns (no abort, no hang) with a
//! status the reference allows; a call the state machine forbids is
//! fmi2Error and changes nothing; outputs after a successful call are
//! finite; time never passes the stop time.
//!
//! Fixed seed and budget here (CI); `VISYNC_FUZZ_CASES=N` and
//! `VISYNC_FUZZ_SEED=S` run more or other sequences.

mod common;

use common::*;
use fmi_sys::fmi2::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use visync_fmu::api::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fsm {
    Instantiated,
    Init,
    StepComplete,
    StepFailed,
    Terminated,
    Error,
}

#[derive(Clone, Debug)]
enum Op {
    Instantiate {
        network: bool,
    },
    InstantiateBadGuid,
    Free(usize),
    Setup {
        start: f64,
        stop: Option<f64>,
    },
    Enter(usize),
    Exit(usize),
    Terminate(usize),
    Reset(usize),
    DoStep {
        at: usize,
        t_off: f64,
        h: f64,
    },
    Get {
        at: usize,
        vr: u32,
    },
    Set {
        at: usize,
        vr: u32,
        x: f64,
    },
    GetState(usize),
    SetState {
        at: usize,
        state: usize,
    },
    FreeState {
        at: usize,
        state: usize,
    },
    RoundTrip {
        at: usize,
        state: usize,
        flip: Option<usize>,
    },
    Fake,
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(1.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-1e308),
        Just(1e308),
        -10.0..10.0f64,
    ]
}

fn step_size() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => Just(1e-3),
        1 => Just(2e-3),
        1 => Just(1.5e-3),
        1 => Just(0.0),
        1 => Just(-1e-3),
        1 => Just(f64::NAN),
        1 => Just(1e6),
        1 => Just(1e300),
        1 => Just(1e308),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    let i = 0..4usize;
    prop_oneof![
        2 => any::<bool>().prop_map(|network| Op::Instantiate { network }),
        1 => Just(Op::InstantiateBadGuid),
        1 => i.clone().prop_map(Op::Free),
        1 => (
            prop_oneof![Just(0.0), Just(1.0), Just(f64::NAN)],
            prop_oneof![Just(None), Just(Some(0.01)), Just(Some(-1.0)), Just(Some(f64::NAN))]
        )
            .prop_map(|(start, stop)| Op::Setup { start, stop }),
        3 => i.clone().prop_map(Op::Enter),
        3 => i.clone().prop_map(Op::Exit),
        1 => i.clone().prop_map(Op::Terminate),
        1 => i.clone().prop_map(Op::Reset),
        8 => (i.clone(), prop_oneof![4 => Just(0.0), 1 => Just(1e-3), 1 => Just(-5.0)], step_size())
            .prop_map(|(at, t_off, h)| Op::DoStep { at, t_off, h }),
        3 => (i.clone(), 0..400u32).prop_map(|(at, vr)| Op::Get { at, vr }),
        3 => (i.clone(), 0..400u32, value()).prop_map(|(at, vr, x)| Op::Set { at, vr, x }),
        2 => i.clone().prop_map(Op::GetState),
        2 => (i.clone(), 0..4usize).prop_map(|(at, state)| Op::SetState { at, state }),
        1 => (i.clone(), 0..4usize).prop_map(|(at, state)| Op::FreeState { at, state }),
        2 => (i.clone(), 0..4usize, prop::option::of(0..100_000usize))
            .prop_map(|(at, state, flip)| Op::RoundTrip { at, state, flip }),
        1 => Just(Op::Fake),
    ]
}

/// One instance as the reference model sees it.
struct Inst {
    c: fmi2Component,
    network: bool,
    fsm: Fsm,
    live: bool,
    stop: Option<f64>,
    n_vars: u32,
}

/// A state handle, its owner and the FSM state it captured.
struct State {
    s: fmi2FMUstate,
    owner: usize,
    fsm: Fsm,
    live: bool,
}

struct World {
    insts: Vec<Inst>,
    states: Vec<State>,
    _dirs: Vec<tempfile::TempDir>,
    guid: String,
    uri: String,
}

fn allowed(fsm: Fsm, set: &[Fsm]) -> bool {
    set.contains(&fsm)
}

use Fsm::*;
const GET: &[Fsm] = &[Init, StepComplete, StepFailed, Terminated, Error];
const SET: &[Fsm] = &[Instantiated, Init, StepComplete];

impl World {
    fn new() -> World {
        let text = ch4_text();
        let model = visync_core::Model::from_toml(&text, "ch4_pose.toml").expect("valid");
        let (dir, uri) = network_resources(&text);
        World {
            insts: vec![],
            states: vec![],
            _dirs: vec![dir],
            guid: visync_fmu::network_description(&model).1,
            uri,
        }
    }

    /// Pick instance slot `k` (may be freed: a stale handle).
    fn inst(&self, k: usize) -> Option<usize> {
        (!self.insts.is_empty()).then(|| k % self.insts.len())
    }

    fn outputs_finite(&self, k: usize) -> Result<(), TestCaseError> {
        let i = &self.insts[k];
        if !allowed(i.fsm, GET) {
            return Ok(());
        }
        let vrs: Vec<u32> = (0..i.n_vars).collect();
        let mut v = vec![0.0; vrs.len()];
        // Booleans and integers are read as Reals: those vrs give fmi2Error;
        // read one by one and check the Reals only.
        for (n, vr) in vrs.iter().enumerate() {
            let s = unsafe { fmi2GetReal(i.c, vr, 1, &mut v[n]) };
            if s == OK {
                prop_assert!(
                    v[n].is_finite(),
                    "vr {vr} = {} after a successful call",
                    v[n]
                );
            }
        }
        Ok(())
    }

    fn apply(&mut self, op: &Op) -> Result<(), TestCaseError> {
        match *op {
            Op::Instantiate { network } => {
                if self.insts.iter().filter(|i| i.live).count() >= 4 {
                    return Ok(());
                }
                let name = format!("fuzz{}", self.insts.len());
                let c = if network {
                    instantiate(&name, &self.guid, Some(&self.uri))
                } else {
                    instantiate(&name, &visync_fmu::agent_description().1, None)
                };
                prop_assert!(!c.is_null());
                let n_vars = if network {
                    let m = visync_core::Model::from_toml(&ch4_text(), "x").expect("valid");
                    visync_fmu::network::table(&m).0.vars.len() as u32
                } else {
                    visync_fmu::agent::table().0.vars.len() as u32
                };
                self.insts.push(Inst {
                    c,
                    network,
                    fsm: Instantiated,
                    live: true,
                    stop: None,
                    n_vars,
                });
            }
            Op::InstantiateBadGuid => {
                let c = instantiate("fuzz_bad", "{not-a-guid}", Some(&self.uri));
                prop_assert!(c.is_null());
                let c = instantiate("fuzz_bad", "{not-a-guid}", None);
                prop_assert!(c.is_null());
            }
            Op::Free(k) => {
                if let Some(k) = self.inst(k) {
                    unsafe { fmi2FreeInstance(self.insts[k].c) };
                    self.insts[k].live = false;
                    for s in self.states.iter_mut().filter(|s| s.owner == k) {
                        s.live = false;
                    }
                }
            }
            Op::Setup { start, stop } => {
                let Some(k) = self.insts.iter().rposition(|i| i.live) else {
                    return Ok(());
                };
                let i = &mut self.insts[k];
                let s = unsafe {
                    fmi2SetupExperiment(
                        i.c,
                        0,
                        0.0,
                        start,
                        stop.is_some() as i32,
                        stop.unwrap_or(0.0),
                    )
                };
                let valid_start = start.is_finite() && (start == 0.0 || !i.network);
                let valid_stop = match stop {
                    None => true,
                    Some(x) => x.is_finite() && x >= start,
                };
                if i.fsm == Instantiated && valid_start && valid_stop {
                    prop_assert_eq!(s, OK);
                    i.stop = stop;
                } else {
                    prop_assert_eq!(s, ERROR);
                }
            }
            Op::Enter(k) | Op::Exit(k) | Op::Terminate(k) | Op::Reset(k) => {
                let Some(k) = self.inst(k) else { return Ok(()) };
                let i = &mut self.insts[k];
                let s = unsafe {
                    match op {
                        Op::Enter(_) => fmi2EnterInitializationMode(i.c),
                        Op::Exit(_) => fmi2ExitInitializationMode(i.c),
                        Op::Terminate(_) => fmi2Terminate(i.c),
                        _ => fmi2Reset(i.c),
                    }
                };
                if !i.live {
                    prop_assert_eq!(s, ERROR, "call on a freed instance");
                    return Ok(());
                }
                let (legal, next) = match op {
                    Op::Enter(_) => (i.fsm == Instantiated, Init),
                    Op::Exit(_) => (i.fsm == Init, StepComplete),
                    Op::Terminate(_) => (matches!(i.fsm, StepComplete | StepFailed), Terminated),
                    _ => (true, Instantiated),
                };
                if !legal {
                    prop_assert_eq!(s, ERROR, "{:?} in {:?}", op, i.fsm);
                } else if matches!(op, Op::Exit(_)) && s == ERROR {
                    // Parameters the core's validation refuses.
                    prop_assert!(!i.network, "a network has no parameters to refuse");
                    i.fsm = Error;
                } else {
                    prop_assert_eq!(s, OK, "{:?} in {:?}", op, i.fsm);
                    i.fsm = next;
                    if next == Instantiated {
                        i.stop = None;
                    }
                }
            }
            Op::DoStep { at, t_off, h } => {
                let Some(k) = self.inst(at) else {
                    return Ok(());
                };
                let i = &self.insts[k];
                let now = if i.live && matches!(i.fsm, StepComplete | StepFailed | Terminated) {
                    time(i.c)
                } else {
                    0.0
                };
                let s = unsafe { fmi2DoStep(i.c, now + t_off, h, 1) };
                prop_assert!([OK, DISCARD, ERROR].contains(&s), "status {}", s);
                if !i.live || i.fsm != StepComplete {
                    prop_assert_eq!(s, ERROR, "doStep in {:?} (live {})", i.fsm, i.live);
                    return Ok(());
                }
                let after = time(i.c);
                if s == ERROR {
                    prop_assert_eq!(after, now, "a refused step moved the time");
                }
                if let Some(stop) = i.stop {
                    prop_assert!(
                        after <= stop + 1e-9,
                        "t = {} beyond stopTime {}",
                        after,
                        stop
                    );
                }
                if s == DISCARD && i.network {
                    self.insts[k].fsm = StepFailed;
                }
                if s != ERROR {
                    self.outputs_finite(k)?;
                }
            }
            Op::Get { at, vr } => {
                let Some(k) = self.inst(at) else {
                    return Ok(());
                };
                let i = &self.insts[k];
                let mut x = 0.0;
                let s = unsafe { fmi2GetReal(i.c, &vr, 1, &mut x) };
                if !i.live || !allowed(i.fsm, GET) || vr >= i.n_vars {
                    prop_assert_eq!(s, ERROR);
                } else if s == OK {
                    prop_assert!(x.is_finite());
                }
            }
            Op::Set { at, vr, x } => {
                let Some(k) = self.inst(at) else {
                    return Ok(());
                };
                let i = &self.insts[k];
                let s = unsafe { fmi2SetReal(i.c, &vr, 1, &x) };
                prop_assert!([OK, DISCARD, ERROR].contains(&s));
                if !i.live || !allowed(i.fsm, SET) || vr >= i.n_vars {
                    prop_assert_eq!(s, ERROR);
                }
                if s == OK {
                    prop_assert!(x.is_finite(), "accepted {}", x);
                }
            }
            Op::GetState(at) => {
                let Some(k) = self.inst(at) else {
                    return Ok(());
                };
                let i = &self.insts[k];
                let (s, st) = get_state(i.c);
                if !i.live {
                    prop_assert_eq!(s, ERROR);
                    prop_assert!(st.is_null());
                } else {
                    prop_assert_eq!(s, OK);
                    self.states.push(State {
                        s: st,
                        owner: k,
                        fsm: i.fsm,
                        live: true,
                    });
                }
            }
            Op::SetState { at, state } | Op::FreeState { at, state } => {
                let (Some(k), false) = (self.inst(at), self.states.is_empty()) else {
                    return Ok(());
                };
                let n = state % self.states.len();
                let st = &self.states[n];
                let i = &self.insts[k];
                let set = matches!(op, Op::SetState { .. });
                let s = unsafe {
                    if set {
                        fmi2SetFMUstate(i.c, st.s)
                    } else {
                        fmi2FreeFMUstate(i.c, &mut { st.s })
                    }
                };
                let ok = i.live && st.live && st.owner == k;
                prop_assert_eq!(s, if ok { OK } else { ERROR }, "{:?}", op);
                if ok && set {
                    self.insts[k].fsm = st.fsm;
                } else if ok {
                    self.states[n].live = false;
                }
            }
            Op::RoundTrip { at, state, flip } => {
                let (Some(k), false) = (self.inst(at), self.states.is_empty()) else {
                    return Ok(());
                };
                let n = state % self.states.len();
                let (st, i) = (&self.states[n], &self.insts[k]);
                if !(i.live && st.live && st.owner == k) {
                    let mut size = 0;
                    prop_assert_eq!(
                        unsafe { fmi2SerializedFMUstateSize(i.c, st.s, &mut size) },
                        ERROR
                    );
                    return Ok(());
                }
                let mut b = serialize(i.c, st.s);
                if let Some(f) = flip {
                    let f = f % (8 * b.len());
                    b[f / 8] ^= 1 << (f % 8);
                }
                let (s, new) = deserialize(i.c, &b);
                prop_assert_eq!(s, if flip.is_some() { ERROR } else { OK });
                if s == OK {
                    self.states.push(State {
                        s: new,
                        owner: k,
                        fsm: st.fsm,
                        live: true,
                    });
                }
            }
            Op::Fake => {
                let mut junk = [0u64; 4];
                let fake = junk.as_mut_ptr() as fmi2Component;
                prop_assert_eq!(unsafe { fmi2DoStep(fake, 0.0, 1e-3, 1) }, ERROR);
                prop_assert_eq!(unsafe { fmi2Terminate(fake) }, ERROR);
                unsafe { fmi2FreeInstance(fake) };
                prop_assert_eq!(junk, [0u64; 4]);
            }
        }
        Ok(())
    }

    fn free_all(&mut self) {
        for i in self.insts.iter().filter(|i| i.live) {
            unsafe { fmi2FreeInstance(i.c) };
        }
    }
}

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn random_call_sequences_follow_the_state_machine() {
    let config = Config {
        cases: env("VISYNC_FUZZ_CASES", 1000) as u32,
        failure_persistence: None,
        ..Config::default()
    };
    let mut seed = [0u8; 32];
    seed[..8].copy_from_slice(&env("VISYNC_FUZZ_SEED", 2013).to_le_bytes());
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &seed));
    let sequences = prop::collection::vec(op(), 1..60);
    runner
        .run(&sequences, |ops| {
            let mut w = World::new();
            let r = ops.iter().try_for_each(|o| w.apply(o));
            w.free_all();
            r
        })
        .unwrap();
}
