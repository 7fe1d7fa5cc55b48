//! The machine's single-core streaming bandwidth, STREAM's four loops
//! (copy `c = a`, scale `b = s c`, add `c = a + b`, triad `a = b + s c`) over
//! three arrays of `MB` megabytes each (default 256: far beyond any last
//! level), `REPS` times (default 10), best time of each loop: the floor
//! a memory-bound step cannot go below (BENCHMARKS.md session 10,
//! design.md §5 "The floor"). Bounded: 3 × MB of memory, REPS × 4 sweeps.
//! Prints STREAM's bytes (the reads and writes of the loop, 16 or 24 bytes an
//! element) and what the memory moves (a written line is read first, so a
//! write costs twice: 24 or 32 bytes an element).
//!
//! `cargo run --release -p visync-core --example stream [MB] [REPS]`

use std::hint::black_box;
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("usage: stream [MB] [REPS]"))
        .collect();
    let mb = args.first().copied().unwrap_or(256).clamp(1, 4096);
    let reps = args.get(1).copied().unwrap_or(10).clamp(1, 100);
    let n = mb * (1 << 20) / 8;
    let (mut a, mut b, mut c) = (vec![1.0f64; n], vec![2.0f64; n], vec![0.0f64; n]);
    let s = black_box(3.0);
    // (name, STREAM bytes per element, bytes the memory moves per element).
    let loops = [
        ("copy", 16, 24),
        ("scale", 16, 24),
        ("add", 24, 32),
        ("triad", 24, 32),
    ];
    let mut best = [f64::INFINITY; 4];
    for _ in 0..reps {
        for (l, t) in best.iter_mut().enumerate() {
            let t0 = Instant::now();
            match l {
                0 => c.copy_from_slice(&a),
                1 => b.iter_mut().zip(&c).for_each(|(b, c)| *b = s * c),
                2 => c
                    .iter_mut()
                    .zip(a.iter().zip(&b))
                    .for_each(|(c, (a, b))| *c = a + b),
                _ => a
                    .iter_mut()
                    .zip(b.iter().zip(&c))
                    .for_each(|(a, (b, c))| *a = b + s * c),
            }
            black_box((&a, &b, &c));
            *t = t.min(t0.elapsed().as_secs_f64());
        }
    }
    println!("{mb} MB a array, {reps} repetitions, best of each (GB/s = 1e9 bytes/s)");
    for ((name, stream, moved), t) in loops.iter().zip(best) {
        let gb = |bytes: usize| (bytes * n) as f64 / t / 1e9;
        println!(
            "{name:<6} {:>8.2} ms  STREAM {:>6.2} GB/s  moved (write = read + write) {:>6.2} GB/s",
            t * 1e3,
            gb(*stream),
            gb(*moved)
        );
    }
    // Latency: a dependent chase through one random cycle over `a`'s
    // memory, one 64-byte line a hop (what a read the prefetchers cannot
    // guess costs, e.g. a target's pose in a large random tree).
    let lines = n / 8;
    let mut next: Vec<u32> = (0..lines as u32).collect();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    for i in (1..lines).rev() {
        // Sattolo's shuffle: one cycle through every line.
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        next.swap(i, (x % i as u64) as usize);
    }
    for (l, &to) in next.iter().enumerate() {
        a[l * 8] = to as f64;
    }
    let hops = lines.min(1 << 22);
    let mut at = 0usize;
    // One pass to warm what of the cycle the caches and TLBs can hold.
    for _ in 0..hops {
        at = a[at * 8] as usize;
    }
    let t0 = Instant::now();
    for _ in 0..hops {
        at = a[at * 8] as usize;
    }
    let t = t0.elapsed().as_secs_f64();
    println!(
        "chase  {:>8.1} ns a dependent random line ({hops} hops, ended at {at})",
        t / hops as f64 * 1e9
    );
    println!("check {}", a[n / 2] + b[n / 3] + c[n - 1]);
}
