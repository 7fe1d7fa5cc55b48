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

/// Turns of a run: each case gets `seconds / TURNS` (at least one window)
/// a turn, so `seconds` in all.
const TURNS: u32 = 8;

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

/// One tree's cases.
struct Tree {
    bodies: usize,
    start: Simulation,
    one: Simulation,
    par: Simulation,
    part_start: Simulation,
    /// `threads` copies of `part_start`; the first also runs alone.
    parts: Vec<Simulation>,
    t_one: Timed,
    t_par: Timed,
    t_part: Timed,
    t_parts: Vec<Timed>,
}

/// What the run measured of one tree, ns per step.
pub struct Row {
    pub bodies: usize,
    /// Bytes of the tree's arrays ([`Simulation::footprint`]).
    pub bytes: usize,
    /// On one thread.
    pub one: f64,
    /// On `threads` threads (`NaN` for one thread).
    pub par: f64,
    /// The machine's ceiling for the split ([`Tree::ceiling`]; `NaN` for
    /// one thread or when not asked for).
    pub ceiling: f64,
    /// Bodies of each tree of the ceiling.
    pub part_bodies: usize,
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
        let mut par = start.clone();
        par.set_threads(threads);
        let (part_start, parts) = if threads > 1 && ceiling {
            let p = build((bodies / threads).max(2));
            let parts = (0..threads).map(|_| p.clone()).collect();
            (p, parts)
        } else {
            (start.clone(), vec![])
        };
        Tree {
            bodies,
            one: start.clone(),
            start,
            par,
            part_start,
            parts,
            t_one: Timed::default(),
            t_par: Timed::default(),
            t_part: Timed::default(),
            t_parts: vec![Timed::default(); threads],
        }
    }

    /// One turn: a slice of each case.
    fn turn(&mut self, threads: usize, steps: u64, ns: f64, fixed: bool) {
        let (t, w) = slice(&mut self.one, &self.start, steps, ns, fixed);
        self.t_one.add(t, w * steps);
        if threads > 1 {
            let (t, w) = slice(&mut self.par, &self.start, steps, ns, fixed);
            self.t_par.add(t, w * steps);
        }
        if self.parts.is_empty() {
            return;
        }
        let (t, w) = slice(&mut self.parts[0], &self.part_start, steps, ns, fixed);
        self.t_part.add(t, w * steps);
        // As many windows at once as the first ran alone: all reset, then
        // all start at the barrier; each times its own.
        let go = std::sync::Barrier::new(self.parts.len());
        let from = &self.part_start;
        std::thread::scope(|s| {
            let running: Vec<_> = self
                .parts
                .iter_mut()
                .map(|sim| {
                    let go = &go;
                    s.spawn(move || {
                        sim.reset_to(from);
                        go.wait();
                        (0..w).map(|_| window(sim, from, steps)).sum::<u128>()
                    })
                })
                .collect();
            for (acc, h) in self.t_parts.iter_mut().zip(running) {
                acc.add(h.join().expect("a timing thread panicked"), w * steps);
            }
        });
    }

    /// The speedup the machine gives `threads` independent trees of
    /// `n / threads` bodies against one of them alone: their throughput at
    /// once (Σ 1 / ns per step) over one alone's. A split of the n-body
    /// step among `threads` threads does the same work on the same cores
    /// and the same amount of memory, plus its hand-overs: it should not
    /// beat this.
    fn ceiling(&self) -> f64 {
        let alone = self.t_part.per_step();
        alone * self.t_parts.iter().map(|t| 1.0 / t.per_step()).sum::<f64>()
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
    let turns = if fixed.is_some() { 1 } else { TURNS };
    let ns = seconds * 1e9 / TURNS as f64;
    for _ in 0..turns {
        for t in &mut trees {
            t.turn(threads, steps, ns, fixed.is_some());
        }
    }
    trees
        .iter()
        .map(|t| {
            let split = threads > 1;
            Row {
                bodies: t.bodies,
                bytes: t.start.footprint().total(),
                one: t.t_one.per_step(),
                par: if split { t.t_par.per_step() } else { f64::NAN },
                ceiling: if t.parts.is_empty() {
                    f64::NAN
                } else {
                    t.ceiling()
                },
                part_bodies: t.part_start.model().bodies.len(),
            }
        })
        .collect()
}
