//! The core-to-core round trip: two threads of this process hand one cache
//! line back and forth (`benches/probes/core_round_trip.c` without the
//! pinning). On a VM it tells where the host runs the vCPUs: ≈ 100 ns on
//! cores that share a last-level cache, ≈ 350 ns on distant ones, where a
//! step split over threads pays more for the data its threads share
//! (BENCHMARKS.md, session 14). The 2-thread rows of `visync bench` print
//! it before and after, since the host moves the vCPUs within minutes.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Round trips between two checks of the clock.
const BATCH: u64 = 256;

/// A line of its own for the ball (no other data shares its transfers).
#[repr(align(128))]
struct Line(AtomicU64);

/// Nanoseconds a round trip, the median of `slices` slices of `slice`
/// each; `None` with fewer than two CPUs (the two threads would take
/// turns on one, a timeslice a trip).
pub fn nanos(slices: usize, slice: Duration) -> Option<f64> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 || slices == 0 {
        return None;
    }
    let mut ns: Vec<f64> = (0..slices).map(|_| one_slice(slice)).collect();
    Some(super::median(&mut ns))
}

/// One slice: the calling thread serves odd numbers, its partner answers
/// with the next even one; at least one batch, then batches until `slice`.
/// The waits are bare loads, as in the C probe: a `pause` in them halves
/// the reading (fewer loads compete with the line's transfer), and the
/// bench's readings are to compare with the probe's (≈ 100 and ≈ 350 ns).
fn one_slice(slice: Duration) -> f64 {
    let ball = Line(AtomicU64::new(0));
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            let mut want = 1;
            let mut polls = 0u32;
            loop {
                let v = ball.0.load(Ordering::Acquire);
                if v == want {
                    ball.0.store(v + 1, Ordering::Release);
                    want += 2;
                } else {
                    // The stop flag seldom: each load of it is one poll of
                    // the ball fewer, which would lower the reading.
                    polls = polls.wrapping_add(1);
                    if polls.is_multiple_of(4096) && stop.load(Ordering::Relaxed) {
                        return;
                    }
                }
            }
        });
        let t0 = Instant::now();
        let mut v = 0;
        let mut trips = 0u64;
        while trips == 0 || t0.elapsed() < slice {
            for _ in 0..BATCH {
                ball.0.store(v + 1, Ordering::Release);
                while ball.0.load(Ordering::Acquire) != v + 2 {}
                v += 2;
            }
            trips += BATCH;
        }
        let ns = t0.elapsed().as_nanos() as f64 / trips as f64;
        // The partner sees the ball at v (not its next odd number) and
        // stops; the scope joins it.
        stop.store(true, Ordering::Relaxed);
        ns
    })
}

/// A reading around one slice of a split (`visync bench` tallies each turn
/// by it): the median of three 1 ms slices, a few milliseconds in all.
pub fn quick() -> Option<f64> {
    nanos(3, Duration::from_millis(1))
}

/// Where the host ran the two threads' cores, by the readings before and
/// after something: both near, or both distant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    Near,
    Distant,
}

impl Placement {
    /// Both placements, in the order of [`Placement::index`].
    pub const ALL: [Placement; 2] = [Placement::Near, Placement::Distant];

    /// `None` when the readings disagree (the host moved a vCPU between
    /// them) or there are none (one CPU).
    pub fn of(before: Option<f64>, after: Option<f64>) -> Option<Placement> {
        let (b, a) = (before?, after?);
        if b.max(a) < NEAR_AT_MOST {
            Some(Placement::Near)
        } else if b.min(a) >= NEAR_AT_MOST {
            Some(Placement::Distant)
        } else {
            None
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Placement::Near => "near",
            Placement::Distant => "distant",
        }
    }
}

/// The bench's line for two readings.
pub fn line(before: Option<f64>, after: Option<f64>) -> String {
    match (before, after) {
        (Some(b), Some(a)) => format!(
            "{b:.0} ns before the thread rows, {a:.0} ns after ({}: {})",
            Placement::of(before, after).map_or("moved", Placement::name),
            "≈ 100 ns on cores that share a last-level cache, ≈ 350 ns on distant ones, where the split loses more; BENCHMARKS.md session 14"
        ),
        _ => "one CPU: no round trip".into(),
    }
}

/// Readings below this: the two threads' cores share a last-level cache
/// (this VM's readings: 80–145 ns, or 330–420 ns).
const NEAR_AT_MOST: f64 = 250.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_trip_takes_time_and_the_line_names_the_placement() {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let ns = nanos(3, Duration::from_millis(5));
        if cpus < 2 {
            assert_eq!(ns, None);
        } else {
            // Two transfers of a line between cores: more than a
            // nanosecond (how much more is the host's placement).
            let ns = ns.expect("two CPUs");
            assert!(ns.is_finite() && ns > 1.0, "{ns} ns");
        }
        assert!(line(Some(90.0), Some(120.0)).contains("(near:"));
        assert!(line(Some(350.0), Some(400.0)).contains("(distant:"));
        assert!(line(Some(90.0), Some(400.0)).contains("(moved:"));
        assert_eq!(line(None, None), "one CPU: no round trip");
        assert_eq!(
            Placement::of(Some(90.0), Some(249.0)),
            Some(Placement::Near)
        );
        assert_eq!(
            Placement::of(Some(250.0), Some(400.0)),
            Some(Placement::Distant)
        );
        assert_eq!(Placement::of(Some(90.0), Some(400.0)), None);
        assert_eq!(Placement::of(None, Some(90.0)), None);
        for p in Placement::ALL {
            assert_eq!(Placement::ALL[p.index()], p);
        }
    }
}
