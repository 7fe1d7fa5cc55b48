//! Instruction-count harness (not a timing benchmark): steps the bench's
//! 101-body tree (`visync_core::tree::random_tree(101, CAMERA, 1)`, 100
//! edges) a fixed number of times and prints the final state's digest.
//! `valgrind --tool=callgrind --collect-atstart=no
//! --toggle-collect='*Simulation::step*' target/release/examples/edge_steps
//! pinhole 500` counts the steps alone (BENCHMARKS.md, session 9).

fn main() {
    let mut args = std::env::args().skip(1);
    let camera = args.next().unwrap_or_else(|| "pinhole".into());
    let steps: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(500);
    if camera != "pinhole" && camera != "panoramic" {
        eprintln!("usage: edge_steps [pinhole|panoramic] [steps]");
        std::process::exit(2);
    }
    let mut model = visync_core::tree::random_tree(101, &camera, 1);
    model.steps = steps;
    let mut sim = match visync_core::Simulation::new(model) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("edge_steps: {e}");
            std::process::exit(1);
        }
    };
    let mut n = 0u64;
    while !sim.is_done() {
        let _ = sim.step();
        n += 1;
    }
    println!("{camera}: {n} steps, digest {}", sim.fingerprint());
}
