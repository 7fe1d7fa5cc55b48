//! The FMUs called as a hostile master would: oversized steps, corrupted
//! serialised states, non-finite steps, freed and made-up pointers. Every
//! call must come back with a status (no hang, no abort, no segfault) and
//! a refused call must leave the instance as it was.

mod common;

use common::*;
use fmi_sys::fmi2::*;
use visync_fmu::api::*;

fn ch4_model() -> visync_core::Model {
    visync_core::Model::from_toml(&ch4_text(), "ch4_pose.toml").expect("valid")
}

#[test]
fn network_do_step_refuses_steps_beyond_the_stop_time_and_the_per_call_cap() {
    let (c, _dir) = network("hard_stop");
    initialise(c, Some(5.0));
    unsafe {
        assert_eq!(fmi2DoStep(c, 0.0, 1e-3, 1), OK);
        // One step past the experiment's stop time (5 s).
        assert_eq!(fmi2DoStep(c, 1e-3, 5.0, 1), ERROR);
        // 10⁹ and 10³⁰³ steps: refused at once, not run.
        assert_eq!(fmi2DoStep(c, 1e-3, 1e6, 1), ERROR);
        assert_eq!(fmi2DoStep(c, 1e-3, 1e300, 1), ERROR);
    }
    assert_eq!(time(c), 1e-3, "a refused step moves nothing");
    let log = lines("hard_stop");
    assert!(
        log.iter().any(|l| l.contains("beyond stopTime = 5")),
        "{log:?}"
    );
    // Up to the stop time exactly is fine.
    assert_eq!(unsafe { fmi2DoStep(c, 1e-3, 5.0 - 1e-3, 1) }, OK);
    assert_eq!(time(c), 5.0);
    unsafe { fmi2FreeInstance(c) };

    // Without a stop time the per-call cap still bounds a call.
    let (c, _dir) = network("hard_cap");
    initialise(c, None);
    let h = ch4_model().h;
    let too_many = (visync_fmu::network::MAX_STEPS_PER_CALL + 1) as f64 * h;
    assert_eq!(unsafe { fmi2DoStep(c, 0.0, too_many, 1) }, ERROR);
    assert_eq!(unsafe { fmi2DoStep(c, 0.0, 1e300, 1) }, ERROR);
    assert_eq!(time(c), 0.0);
    let log = lines("hard_cap");
    assert!(
        log.iter()
            .any(|l| l.contains("at most 100000 per fmi2DoStep")),
        "{log:?}"
    );
    unsafe { fmi2FreeInstance(c) };
}

#[test]
fn every_altered_serialised_state_is_refused_and_the_original_restores_exactly() {
    let (c, _dir) = network("hard_state");
    initialise(c, None);
    let model = ch4_model();
    let (_, l) = visync_fmu::network::table(&model);
    let vrs: Vec<u32> = (0..6 * model.bodies.len() as u32)
        .map(|k| l.bodies + k)
        .collect();
    assert_eq!(unsafe { fmi2DoStep(c, 0.0, 10.0 * model.h, 1) }, OK);
    let (st, s) = get_state(c);
    assert_eq!(st, OK);
    let bytes = serialize(c, s);

    // One bit flipped in every header byte, then in bytes all over the
    // snapshot and the checksum: each one refused.
    let mut positions: Vec<usize> = (0..64.min(bytes.len())).collect();
    positions.extend((64..bytes.len()).step_by(37));
    positions.extend(bytes.len().saturating_sub(40)..bytes.len());
    let mut accepted = vec![];
    for (n, &i) in positions.iter().enumerate() {
        let mut b = bytes.clone();
        b[i] ^= 1 << (n % 8);
        let (st, s2) = deserialize(c, &b);
        if st != ERROR {
            accepted.push(i);
            unsafe { fmi2FreeFMUstate(c, &mut { s2 }) };
        }
    }
    assert!(
        accepted.is_empty(),
        "accepted with a flipped bit at {accepted:?}"
    );
    // Truncated, extended: refused.
    for b in [
        &bytes[..bytes.len() - 1],
        &[bytes.as_slice(), &[0u8]].concat()[..],
    ] {
        assert_eq!(deserialize(c, b).0, ERROR);
    }
    assert!(lines("hard_state")
        .iter()
        .any(|l| l.contains("checksum mismatch")));

    // The intact state restores the continuation bit for bit.
    assert_eq!(
        unsafe { fmi2DoStep(c, 10.0 * model.h, 5.0 * model.h, 1) },
        OK
    );
    let (_, after) = get_reals(c, &vrs);
    let (st, s3) = deserialize(c, &bytes);
    assert_eq!(st, OK);
    assert_eq!(unsafe { fmi2SetFMUstate(c, s3) }, OK);
    assert_eq!(time(c), 10.0 * model.h);
    assert_eq!(
        unsafe { fmi2DoStep(c, 10.0 * model.h, 5.0 * model.h, 1) },
        OK
    );
    assert_eq!(get_reals(c, &vrs).1, after);
    unsafe { fmi2FreeInstance(c) };
}

#[test]
fn an_agent_step_that_would_go_non_finite_is_discarded_and_the_state_kept() {
    let c = agent("hard_nan");
    let (_, l) = visync_fmu::agent::table();
    unsafe { assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), OK) };
    assert_eq!(unsafe { fmi2EnterInitializationMode(c) }, OK);
    // An estimate away from the desired pose and a target velocity: the
    // observer input (4.6b) is non-zero, so a huge step overflows.
    let vrs = [l.est0_p, l.est0_p + 1, l.est0_p + 2, l.v_d, l.v_d + 5];
    assert_eq!(set_reals(c, &vrs, &[0.5, -0.2, 1.0, 0.3, 0.2]), OK);
    assert_eq!(unsafe { fmi2ExitInitializationMode(c) }, OK);
    let outs: Vec<u32> = (0..6)
        .map(|k| l.est_p + k)
        .chain((0..6).map(|k| l.out_v + k))
        .collect();
    let (_, before) = get_reals(c, &outs);
    assert_eq!(unsafe { fmi2DoStep(c, 0.0, 1e308, 1) }, DISCARD);
    let (st, kept) = get_reals(c, &outs);
    assert_eq!(st, OK);
    assert_eq!(kept, before, "the discarded step changed the outputs");
    assert!(kept.iter().all(|x| x.is_finite()));
    assert_eq!(time(c), 0.0);
    assert!(lines("hard_nan").iter().any(|l| l.contains("non-finite")));
    // Still usable: an ordinary step from the same point.
    assert_eq!(unsafe { fmi2DoStep(c, 0.0, 1e-3, 1) }, OK);
    assert!(get_reals(c, &outs).1.iter().all(|x| x.is_finite()));
    unsafe { fmi2FreeInstance(c) };
}

#[test]
fn freed_foreign_and_made_up_pointers_are_refused_with_an_error() {
    let a = agent("hard_ptr_a");
    let b = agent("hard_ptr_b");
    initialise(a, None);
    initialise(b, None);
    let (st, s) = get_state(a);
    assert_eq!(st, OK);
    unsafe {
        // A state of another instance.
        assert_eq!(fmi2SetFMUstate(b, s), ERROR);
        let mut foreign = s;
        assert_eq!(fmi2FreeFMUstate(b, &mut foreign), ERROR);
        // A made-up state pointer (the address of a local), and another
        // as the state to overwrite.
        let mut junk = [0u64; 8];
        let bogus = junk.as_mut_ptr() as fmi2FMUstate;
        assert_eq!(fmi2SetFMUstate(a, bogus), ERROR);
        let mut n = 0usize;
        assert_eq!(fmi2SerializedFMUstateSize(a, bogus, &mut n), ERROR);
        let mut slot = bogus;
        assert_eq!(fmi2GetFMUstate(a, &mut slot), ERROR);
        assert_eq!(junk, [0u64; 8], "the FMU wrote through a made-up pointer");
        // Double free of a state; use after free.
        let mut s1 = s;
        assert_eq!(fmi2FreeFMUstate(a, &mut s1), OK);
        assert!(s1.is_null());
        let mut s2 = s;
        assert_eq!(fmi2FreeFMUstate(a, &mut s2), ERROR);
        assert_eq!(fmi2SetFMUstate(a, s), ERROR);
        // States go with their instance.
        let (_, s3) = get_state(a);
        fmi2FreeInstance(a);
        let (_, s4) = get_state(b);
        assert_eq!(fmi2SetFMUstate(b, s3), ERROR);
        assert_eq!(fmi2SetFMUstate(b, s4), OK);
        // Double free, use after free and made-up instances.
        fmi2FreeInstance(a);
        assert_eq!(fmi2DoStep(a, 0.0, 1e-3, 1), ERROR);
        assert_eq!(fmi2Reset(a), ERROR);
        let fake = junk.as_mut_ptr() as fmi2Component;
        assert_eq!(fmi2DoStep(fake, 0.0, 1e-3, 1), ERROR);
        fmi2FreeInstance(fake);
        assert_eq!(junk, [0u64; 8]);
        // The live one is untouched by all this.
        assert_eq!(fmi2DoStep(b, 0.0, 1e-3, 1), OK);
        fmi2FreeInstance(b);
    }
    assert!(lines("hard_ptr_a")
        .iter()
        .any(|l| l.contains("is not a live state of this instance")));
}
