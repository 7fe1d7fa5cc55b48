//! Cost of one `fmi2DoStep` (communication step = h) against one in-process
//! `Simulation::step()` for the same scenario (target ≤ 1.1×), and of one
//! step of the same run as body FMUs under a Jacobi master (get every pose,
//! set every seen pose, step every body; target < 2× the network FMU).
//!
//! `cargo bench -p visync-fmu [-- scenario.toml]`. Calls the exported C
//! entry points of this crate directly (the same code a master reaches
//! through `dlopen`; the indirect call itself costs about a nanosecond).

use std::ffi::CString;
use std::hint::black_box;
use std::time::Instant;
use visync_core::{Model, Simulation};
use visync_fmu::api::*;
use visync_fmu::body::{self, BODY_RESOURCE, POSE_LEN};
use visync_fmu::network::SCENARIO_RESOURCE;
use visync_fmu::network_description;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    v[v.len() / 2]
}

fn main() {
    let path = std::env::args()
        .skip(1)
        .find(|a| a.ends_with(".toml"))
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../models/ch4_pose.toml").into());
    let text = std::fs::read_to_string(&path).expect("scenario");
    let model = Model::from_toml(&text, &path).expect("valid scenario");
    let dir = std::env::temp_dir().join(format!("visync-fmu-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    std::fs::write(dir.join(SCENARIO_RESOURCE), &text).expect("write");
    let (_, guid) = network_description(&model);
    let (guid, res) = (
        CString::new(guid).expect("guid"),
        CString::new(format!("file://{}", dir.display())).expect("uri"),
    );
    let callbacks = fmi_sys::fmi2::fmi2CallbackFunctions {
        // The C logger of fmi-sys (it forwards to `log`, silent here).
        logger: Some(fmi_sys::fmi2::logger::callback_logger_handler),
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: std::ptr::null_mut(),
    };
    let steps = model.steps;
    let h = model.h;
    let reps = 7;
    let (mut inproc, mut fmu) = (vec![], vec![]);
    for _ in 0..reps {
        let mut sim = Simulation::new(model.clone()).expect("sim");
        let t0 = Instant::now();
        for _ in 0..steps {
            black_box(sim.step().ok());
        }
        inproc.push(t0.elapsed().as_secs_f64() / steps as f64);

        unsafe {
            let c = fmi2Instantiate(
                c"bench".as_ptr(),
                fmi_sys::fmi2::fmi2Type_fmi2CoSimulation,
                guid.as_ptr(),
                res.as_ptr(),
                &callbacks,
                0,
                0,
            );
            assert!(!c.is_null(), "instantiate");
            assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), 0);
            assert_eq!(fmi2EnterInitializationMode(c), 0);
            assert_eq!(fmi2ExitInitializationMode(c), 0);
            let t0 = Instant::now();
            for k in 0..steps {
                black_box(fmi2DoStep(c, k as f64 * h, h, 1));
            }
            fmu.push(t0.elapsed().as_secs_f64() / steps as f64);
            fmi2FreeInstance(c);
        }
    }
    // The same run as one body FMU per body under a Jacobi master: read
    // every pose, set every seen pose, step every body (what an SSP costs).
    let mut bodies_cost = vec![];
    let n = model.bodies.len();
    let mut body_res = vec![];
    for i in 0..n {
        let d = dir.join(format!("body{i}"));
        std::fs::create_dir_all(&d).expect("tmp");
        std::fs::write(d.join(SCENARIO_RESOURCE), &text).expect("write");
        std::fs::write(d.join(BODY_RESOURCE), model.bodies[i].id.to_string()).expect("write");
        body_res.push((
            CString::new(body::description(&model, i).1).expect("guid"),
            CString::new(format!("file://{}", d.display())).expect("uri"),
            body::table(&model, i).1,
        ));
    }
    for _ in 0..reps {
        unsafe {
            let cs: Vec<_> = body_res
                .iter()
                .map(|(g, r, _)| {
                    let c = fmi2Instantiate(
                        c"body".as_ptr(),
                        fmi_sys::fmi2::fmi2Type_fmi2CoSimulation,
                        g.as_ptr(),
                        r.as_ptr(),
                        &callbacks,
                        0,
                        0,
                    );
                    assert!(!c.is_null(), "instantiate body");
                    assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), 0);
                    assert_eq!(fmi2EnterInitializationMode(c), 0);
                    assert_eq!(fmi2ExitInitializationMode(c), 0);
                    c
                })
                .collect();
            let pose_vrs: Vec<Vec<u32>> = body_res
                .iter()
                .map(|(_, _, l)| (l.pose..l.pose + POSE_LEN as u32).collect())
                .collect();
            let mut poses = vec![[0.0; POSE_LEN]; n];
            let t0 = Instant::now();
            for k in 0..steps {
                for (c, (vr, p)) in cs.iter().zip(pose_vrs.iter().zip(poses.iter_mut())) {
                    fmi2GetReal(*c, vr.as_ptr(), POSE_LEN, p.as_mut_ptr());
                }
                for (i, (c, (_, _, l))) in cs.iter().zip(&body_res).enumerate() {
                    for (m, (_, e)) in model.edges_of(i).enumerate() {
                        let vr: Vec<u32> = (0..POSE_LEN as u32)
                            .map(|x| l.targets + (POSE_LEN * m) as u32 + x)
                            .collect();
                        fmi2SetReal(*c, vr.as_ptr(), POSE_LEN, poses[e.target].as_ptr());
                    }
                }
                for c in &cs {
                    black_box(fmi2DoStep(*c, k as f64 * h, h, 1));
                }
            }
            bodies_cost.push(t0.elapsed().as_secs_f64() / steps as f64);
            for c in cs {
                fmi2FreeInstance(c);
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let (a, b) = (median(inproc), median(fmu));
    let c = median(bodies_cost);
    println!(
        "scenario {} ({} bodies, {} edges, {steps} steps, median of {reps} runs)",
        model.name,
        model.bodies.len(),
        model.edges.len()
    );
    println!("in-process Simulation::step : {:8.3} µs/step", a * 1e6);
    println!("fmi2DoStep (h)              : {:8.3} µs/step", b * 1e6);
    println!("ratio                       : {:8.3}×", b / a);
    println!("body FMUs, Jacobi (h)       : {:8.3} µs/step", c * 1e6);
    println!("ratio to the network FMU    : {:8.3}×", c / b);
}
