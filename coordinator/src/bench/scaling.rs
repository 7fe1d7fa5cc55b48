//! The scaling run of `visync bench`: random leader-following trees of
//! 10², 10³, … bodies, each timed over the same steps 0..[`WINDOW`] from
//! its start, on one thread and on `threads`, against the machine's own
//! ceiling for a split: `threads` trees of `n / threads` bodies stepped at
//! once, one a thread, against one of them alone.
//!
//! Every case of every tree is measured in turns ([`TURNS`]): a slice of
//! each, then again, so that the ratios the run reports (a tree against
//! the 10² tree, `threads` against one, the pair against one alone) are of
//! cases that shared the same moments of the machine. A VM's speed moves by
//! ±15% from second to second (BENCHMARKS.md, session 13); measured one
//! after the other, the cases of a ratio would carry that into it.
//!
//! The host also moves the vCPUs between cores that share a last-level
//! cache and distant ones, at times within a second, and a split loses
//! more on distant cores. So each split's slice, and each slice of the
//! ceiling's trees at once, sits between two core-to-core readings
//! ([`round_trip::quick`]), and its turn is also tallied by the placement
//! both readings agree on ([`Placement`]): each placement's ratios are of
//! its own turns.

use super::round_trip::{self, Placement};
use std::hint::black_box;
use std::time::Instant;
use visync_core::Simulation;

/// Steps of the window. An edge-step's cost depends on the state (a tree
/// near its goal takes the exponentials' small-angle branch; the 10²-body
/// tree's steps from 3 000 on cost ≈ 11% fewer instructions than its first
/// 30, BENCHMARKS.md session 12), so every tree is timed over the same
/// steps from its start, repeated from a copy of the start: a 10²-body
/// tree's long run against a 10⁵-body tree's first steps would mix the
/// trajectory into the scaling.
pub const WINDOW: u64 = 20;

/// Turns of a run a second (at least [`TURNS`] in all): each case gets
/// `seconds / turns` (at least one window) a turn, so `seconds` in all,
/// in slices of at most 1/8 s, short against the host's moves.
const TURNS: u32 = 8;

/// The turns of a run of `seconds` a case.
fn turns(seconds: f64) -> u32 {
    // `--seconds` is at most an hour (bench's limits); `as` saturates.
    (TURNS as f64 * seconds.ceil().max(1.0)) as u32
}

/// Nanoseconds over steps.
#[derive(Clone, Copy, Default)]
struct Timed {
    ns: u128,
    steps: u64,
}

impl Timed {
    fn per_step(self) -> f64 {
        self.ns as f64 / self.steps.max(1) as f64
    }

    fn add(&mut self, ns: u128, steps: u64) {
        self.ns += ns;
        self.steps += steps;
    }
}

/// The turns of one placement: the baseline case of those turns (one
/// thread, or one tree alone) and the case measured against it (the
/// split, or each of the ceiling's trees at once).
#[derive(Clone, Default)]
struct Tally {
    turns: u32,
    base: Timed,
    par: Vec<Timed>,
}

impl Tally {
    fn add(&mut self, base: (u128, u64), par: impl ExactSizeIterator<Item = (u128, u64)>) {
        self.turns += 1;
        self.base.add(base.0, base.1);
        self.par.resize(par.len(), Timed::default());
        for (acc, (ns, steps)) in self.par.iter_mut().zip(par) {
            acc.add(ns, steps);
        }
    }

    /// (turns, speedup): the throughput of the measured case (Σ 1 / ns per
    /// step of its threads) over the baseline's; `None` without a turn.
    fn speedup(&self) -> Option<(u32, f64)> {
        (self.turns > 0).then(|| {
            let par: f64 = self.par.iter().map(|t| 1.0 / t.per_step()).sum();
            (self.turns, self.base.per_step() * par)
        })
    }
}

/// Speedups by placement ([`Placement::index`]).
pub type ByPlacement = [Option<(u32, f64)>; 2];

fn by_placement(tallies: &[Tally; 2]) -> ByPlacement {
    std::array::from_fn(|p| tallies[p].speedup())
}

/// One tree's cases.
struct Tree {
    bodies: usize,
    start: Simulation,
    one: Timed,
    one_sim: Simulation,
    /// The tree on `threads` threads (more than one).
    par: Option<(Simulation, Timed)>,
    /// The split's turns by placement.
    split_by: [Tally; 2],
    ceiling: Option<Ceiling>,
}

/// The machine's ceiling for a tree's split ([`Ceiling::speedup`]):
/// `threads` trees of `n / threads` bodies.
struct Ceiling {
    start: Simulation,
    /// `threads` copies of `start`; the first also runs alone.
    sims: Vec<Simulation>,
    /// Every turn: one tree alone (the base), all at once (`par`).
    all: Tally,
    /// The turns by the placement around the trees at once.
    by: [Tally; 2],
}

/// What the run measured of one tree, ns per step.
pub struct Row {
    pub bodies: usize,
    /// Bytes of the tree's arrays ([`Simulation::footprint`]).
    pub bytes: usize,
    /// On one thread.
    pub one: f64,
    /// On `threads` threads (more than one).
    pub par: Option<f64>,
    /// The machine's ceiling for the split ([`Ceiling::speedup`]) and the
    /// bodies of each of its trees, when asked for.
    pub ceiling: Option<(f64, usize)>,
    /// The split's (turns, speedup) in the turns of each placement.
    pub split_by: ByPlacement,
    /// The ceiling's likewise.
    pub ceiling_by: ByPlacement,
}

/// One window from a copy of `from` (`reset_to`: the workers kept, and the
/// caches warmed the same way for every case); its ns.
fn window(sim: &mut Simulation, from: &Simulation, steps: u64) -> u128 {
    sim.reset_to(from);
    let t0 = Instant::now();
    for _ in 0..steps {
        let _ = black_box(sim.step());
    }
    t0.elapsed().as_nanos()
}

/// Windows until `slice` ns have passed (`fixed`: one); (ns, windows).
fn slice(
    sim: &mut Simulation,
    from: &Simulation,
    steps: u64,
    slice: f64,
    fixed: bool,
) -> (u128, u64) {
    let (mut ns, mut n) = (0, 0);
    while n == 0 || (!fixed && (ns as f64) < slice) {
        ns += window(sim, from, steps);
        n += 1;
    }
    (ns, n)
}

impl Tree {
    fn new(
        bodies: usize,
        threads: usize,
        ceiling: bool,
        build: &impl Fn(usize) -> Simulation,
    ) -> Tree {
        let start = build(bodies);
        let split = threads > 1;
        let par = split.then(|| {
            let mut par = start.clone();
            par.set_threads(threads);
            (par, Timed::default())
        });
        let ceiling = (split && ceiling).then(|| {
            let start = build((bodies / threads).max(2));
            Ceiling {
                sims: vec![start.clone(); threads],
                start,
                all: Tally::default(),
                by: Default::default(),
            }
        });
        Tree {
            bodies,
            one_sim: start.clone(),
            start,
            one: Timed::default(),
            par,
            split_by: Default::default(),
            ceiling,
        }
    }

    /// One turn: a slice of each case.
    fn turn(&mut self, steps: u64, ns: f64, fixed: bool) {
        let (t, w) = slice(&mut self.one_sim, &self.start, steps, ns, fixed);
        self.one.add(t, w * steps);
        if let Some((sim, timed)) = &mut self.par {
            let before = round_trip::quick();
            let (tp, wp) = slice(sim, &self.start, steps, ns, fixed);
            let after = round_trip::quick();
            timed.add(tp, wp * steps);
            if let Some(p) = Placement::of(before, after) {
                let par = std::iter::once((tp, wp * steps));
                self.split_by[p.index()].add((t, w * steps), par);
            }
        }
        if let Some(c) = &mut self.ceiling {
            c.turn(steps, ns, fixed);
        }
    }

    fn row(&self) -> Row {
        Row {
            bodies: self.bodies,
            bytes: self.start.footprint().total(),
            one: self.one.per_step(),
            par: self.par.as_ref().map(|(_, t)| t.per_step()),
            ceiling: self
                .ceiling
                .as_ref()
                .map(|c| (c.speedup(), c.start.model().bodies.len())),
            split_by: by_placement(&self.split_by),
            ceiling_by: self
                .ceiling
                .as_ref()
                .map_or([None; 2], |c| by_placement(&c.by)),
        }
    }
}

impl Ceiling {
    /// A slice of one tree alone, then as many windows of all at once as
    /// it ran: all start at the barrier; each times its own.
    fn turn(&mut self, steps: u64, ns: f64, fixed: bool) {
        let (t, w) = slice(&mut self.sims[0], &self.start, steps, ns, fixed);
        let go = std::sync::Barrier::new(self.sims.len());
        let from = &self.start;
        let before = round_trip::quick();
        let at_once: Vec<u128> = std::thread::scope(|s| {
            let running: Vec<_> = self
                .sims
                .iter_mut()
                .map(|sim| {
                    let go = &go;
                    s.spawn(move || {
                        go.wait();
                        (0..w).map(|_| window(sim, from, steps)).sum::<u128>()
                    })
                })
                .collect();
            let joined = running.into_iter();
            joined
                .map(|h| h.join().expect("a timing thread panicked"))
                .collect()
        });
        let after = round_trip::quick();
        let par = || at_once.iter().map(|&ns| (ns, w * steps));
        self.all.add((t, w * steps), par());
        if let Some(p) = Placement::of(before, after) {
            self.by[p.index()].add((t, w * steps), par());
        }
    }

    /// The speedup the machine gives `threads` independent trees of
    /// `n / threads` bodies against one of them alone: their throughput at
    /// once (Σ 1 / ns per step) over one alone's. A split of the n-body
    /// step among `threads` threads does the same work on the same cores
    /// and the same amount of memory, plus its hand-overs: it should not
    /// beat this.
    fn speedup(&self) -> f64 {
        self.all.speedup().map_or(f64::NAN, |(_, x)| x)
    }
}

/// Measure the trees of `sizes` bodies (`build(n)`: the start of an
/// n-body tree) on one and on `threads` threads, and (`ceiling`) the
/// machine's ceiling for each split, all in turns; with `fixed`, one
/// window of `fixed` steps each.
pub fn run(
    sizes: &[usize],
    threads: usize,
    ceiling: bool,
    seconds: f64,
    fixed: Option<u64>,
    build: impl Fn(usize) -> Simulation,
) -> Vec<Row> {
    let mut trees: Vec<Tree> = sizes
        .iter()
        .map(|&n| Tree::new(n, threads, ceiling, &build))
        .collect();
    let steps = fixed.unwrap_or(WINDOW).max(1);
    let turns = if fixed.is_some() { 1 } else { turns(seconds) };
    let ns = seconds * 1e9 / turns as f64;
    for _ in 0..turns {
        for t in &mut trees {
            t.turn(steps, ns, fixed.is_some());
        }
    }
    trees.iter().map(Tree::row).collect()
}
