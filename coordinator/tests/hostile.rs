//! Issue 16, hostile inputs, end to end through `visync run` and
//! `visync campaign`: each numbered finding as a test that failed before.
//! Commands are waited for with a bound (a hang fails the test instead of
//! blocking it); nothing asserts a duration.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_visync")
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn model_text(file: &str) -> String {
    std::fs::read_to_string(models().join(file)).unwrap()
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("hostile")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Generous bound on a command that must end by itself (it used to hang).
const BOUND: Duration = Duration::from_secs(120);

/// Wait for `child` at most `BOUND`; kill it and fail if it is still running.
fn wait_bounded(mut child: Child, what: &str) -> Output {
    let t = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > BOUND {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {BOUND:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn visync(args: &[&std::ffi::OsStr], cwd: &Path, what: &str) -> Output {
    let child = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_bounded(child, what)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn write(d: &Path, name: &str, text: &str) -> PathBuf {
    let f = d.join(name);
    std::fs::write(&f, text).unwrap();
    f
}

// ------------------------------------------------ 1. the infinite loop

/// The reproduction of the issue, and the panoramic and feature variants:
/// each ends at validation with the field and the value named.
#[test]
fn the_inputs_that_looped_for_ever_end_in_a_named_error() {
    let d = dir("loop");
    let ch3 = model_text("ch3_attitude_gain_a.toml")
        .replace("lambda = 1.0", "lambda = 1e308")
        .replace("duration = 30.0", "duration = 0.05");
    let ch4 = model_text("ch4_pose.toml").replace("lambda = 400.0", "lambda = 1e308");
    let feat =
        model_text("ch4_pose.toml").replace("[0.9428, 0.0, -0.3333]", "[1e308, 0.0, -0.3333]");
    for (name, text, field) in [
        ("h.toml", ch3, "defaults.camera.lambda = 1e308"),
        ("p.toml", ch4, "defaults.camera.lambda = 1e308"),
        ("f.toml", feat, "defaults.features[1][0] = 1e308"),
    ] {
        let f = write(&d, name, &text);
        let o = visync(
            &[
                "run".as_ref(),
                f.as_os_str(),
                "--no-plots".as_ref(),
                "--out".as_ref(),
                d.join("out").as_os_str(),
            ],
            &d,
            name,
        );
        assert_eq!(o.status.code(), Some(1), "{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("{}: {field}: ", f.display())),
            "{name}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn a_campaign_override_that_overflows_the_image_is_refused_before_running() {
    let d = dir("loop_campaign");
    for backend in ["inproc", "fmu"] {
        let c = write(
            &d,
            "c.toml",
            &format!(
                "name = \"t\"\nscenario = {:?}\nbackend = \"{backend}\"\n[[cases]]\nname = \"a\"\nset = {{ \"defaults.camera.lambda\" = 1e308 }}\n",
                models().join("ch3_attitude_gain_a.toml").display().to_string()
            ),
        );
        let out = d.join("out");
        let o = visync(
            &[
                "campaign".as_ref(),
                c.as_os_str(),
                "--out".as_ref(),
                out.as_os_str(),
            ],
            &d,
            backend,
        );
        assert_eq!(o.status.code(), Some(1), "{backend}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(
            err.contains("cases[0].set.\"defaults.camera.lambda\" = "),
            "{backend}: {err}"
        );
        assert!(
            err.contains("defaults.camera.lambda = 1e308: magnitude above"),
            "{backend}: {err}"
        );
        assert!(!out.exists(), "{backend}: something ran");
    }
}

// ------------------------------------------------ 2. output escapes

#[test]
fn a_scenario_name_cannot_write_outside_the_output_directory() {
    let d = dir("escape");
    let work = d.join("a").join("b");
    std::fs::create_dir_all(&work).unwrap();
    let abs = d.join("abs").display().to_string();
    for name in ["../../x", abs.as_str()] {
        let text = model_text("ch3_attitude_gain_a.toml")
            .replace(
                "name = \"ch3_attitude_gain_a\"",
                &format!("name = {name:?}"),
            )
            .replace("duration = 30.0", "duration = 0.01");
        let f = write(&work, "s.toml", &text);
        let o = visync(
            &["run".as_ref(), f.as_os_str(), "--no-plots".as_ref()],
            &work,
            name,
        );
        assert_eq!(o.status.code(), Some(1), "{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("name = {name:?}: must be a file name")),
            "{}",
            stderr(&o)
        );
    }
    // Nothing was written anywhere: not at ../../x, not at the absolute path, not in out/.
    assert!(!d.join("x").exists() && !d.join("abs").exists() && !work.join("out").exists());
}

// ------------------------------------------------ 3. silently accepted

#[test]
fn a_campaign_edge_with_a_surplus_element_is_refused() {
    let d = dir("edge3");
    let c = write(
        &d,
        "c.toml",
        &format!(
            "name = \"t\"\nscenario = {:?}\n[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"drop_edge\"\nstep = 1\nedge = [2, 1, 3]\n",
            models().join("ch4_pose.toml").display().to_string()
        ),
    );
    let o = visync(
        &["campaign".as_ref(), c.as_os_str(), "--list".as_ref()],
        &d,
        "edge",
    );
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("cases[0].events[0].edge = [2, 1, 3]: invalid length 3"),
        "{err}"
    );
}

// ------------------------------------------------ 4. unbounded reads

#[test]
fn devices_and_oversized_files_are_refused_without_reading_them() {
    let d = dir("devzero");
    let o = visync(&["run".as_ref(), "/dev/zero".as_ref()], &d, "run /dev/zero");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o)
            .contains("/dev/zero: (file) = /dev/zero: not a regular file (a character device)"),
        "{}",
        stderr(&o)
    );
    let c = write(
        &d,
        "c.toml",
        "name = \"t\"\nscenario = \"/dev/zero\"\n[[cases]]\nname = \"a\"\n",
    );
    let o = visync(
        &["campaign".as_ref(), c.as_os_str(), "--list".as_ref()],
        &d,
        "campaign /dev/zero",
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("scenario = /dev/zero: /dev/zero: not a regular file"),
        "{}",
        stderr(&o)
    );
    // A sparse file one byte over the cap: refused from its size.
    let big = d.join("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len((16 << 20) + 1)
        .unwrap();
    let o = visync(&["run".as_ref(), big.as_os_str()], &d, "run big");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("16777217 bytes: larger than the 16777216 bytes"),
        "{}",
        stderr(&o)
    );
    // The agent binary reads its scenario with the same checks.
    let agent = Path::new(bin()).with_file_name("visync-agent");
    for (f, why) in [
        (
            Path::new("/dev/zero"),
            "not a regular file (a character device)",
        ),
        (big.as_path(), "larger than the 16777216 bytes"),
    ] {
        let child = Command::new(&agent)
            .args(["--scenario".as_ref(), f.as_os_str()])
            .args(["--run", "x", "--connect", "tcp/127.0.0.1:9"])
            .current_dir(&d)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let o = wait_bounded(child, "visync-agent on a hostile file");
        assert!(!o.status.success());
        assert!(stderr(&o).contains(why), "{}", stderr(&o));
    }
}

// ------------------------------------------------ 5. messages

#[test]
fn a_huge_value_is_not_echoed_in_full() {
    let d = dir("huge");
    let text = model_text("ch4_pose.toml").replace(
        "kind = \"pose\"",
        &format!("kind = \"{}\"", "x".repeat(100_000)),
    );
    let f = write(&d, "s.toml", &text);
    let o = visync(&["run".as_ref(), f.as_os_str()], &d, "huge");
    assert_eq!(o.status.code(), Some(1));
    assert!(o.stderr.len() < 1000, "{} bytes of stderr", o.stderr.len());
    assert!(stderr(&o).contains("law.kind"), "{}", stderr(&o));
}

// ------------------------------------------------ 6. campaigns

#[test]
fn duplicate_case_names_after_expansion_are_refused_naming_both_origins() {
    let d = dir("dups");
    let scen = models().join("ch4_pose.toml").display().to_string();
    for (sweep, first, second) in [
        (
            "seeds = [1, 1]",
            "cases[0] case #0 (noise.seed = 1)",
            "cases[0] case #1 (noise.seed = 1)",
        ),
        (
            "matrix = { \"noise.pixel_std\" = [0.0, 0.0] }",
            "cases[0] case #0 (noise.pixel_std = 0.0)",
            "cases[0] case #1 (noise.pixel_std = 0.0)",
        ),
    ] {
        let c = write(
            &d,
            "c.toml",
            &format!("name = \"t\"\nscenario = {scen:?}\n[[cases]]\nname = \"a\"\n{sweep}\n"),
        );
        let o = visync(
            &["campaign".as_ref(), c.as_os_str(), "--list".as_ref()],
            &d,
            sweep,
        );
        assert_eq!(o.status.code(), Some(1), "{sweep}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(
            err.contains("two cases have the same name"),
            "{sweep}: {err}"
        );
        assert!(
            err.contains(first) && err.contains(second),
            "{sweep}: {err}"
        );
    }
}

// ------------------------------------------------ Ctrl-C

/// Topics of an MCAP file, which must be readable to its summary section.
fn mcap_messages(path: &Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        m.unwrap(); // every message decodes: the recording was closed cleanly
        n += 1;
    }
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "{} not finished",
        path.display()
    );
    n
}

/// Start `args`, wait (bounded) until `ready` exists, send SIGINT; returns
/// the output and the time from SIGINT to exit (reported, not asserted).
fn interrupt_when(args: &[&std::ffi::OsStr], cwd: &Path, ready: &Path) -> (Output, Duration) {
    let child = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !ready.exists() {
        assert!(t.elapsed() < BOUND, "{} never appeared", ready.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the loop start writing.
    std::thread::sleep(Duration::from_millis(200));
    let sent = Instant::now();
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let o = wait_bounded(child, "interrupted command");
    (o, sent.elapsed())
}

#[test]
fn ctrl_c_stops_a_run_and_keeps_the_recording_readable() {
    let d = dir("ctrlc_run");
    // 2e6 steps: far longer than the test.
    let text = model_text("ch4_pose.toml").replace("duration = 5.0", "duration = 2000.0");
    let f = write(&d, "long.toml", &text);
    let out = d.join("out");
    let (o, took) = interrupt_when(
        &[
            "run".as_ref(),
            f.as_os_str(),
            "--no-plots".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ],
        &d,
        &out.join("run.mcap"),
    );
    eprintln!(
        "visync run: exit {:?} {took:?} after SIGINT",
        o.status.code()
    );
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(
        s["aborted"]
            .as_str()
            .unwrap()
            .starts_with("interrupted at step"),
        "{s}"
    );
    // The summary counts the steps taken: interrupted, so fewer than the
    // 2e6 planned, and the abort names the same step.
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 2_000_000, "{s}");
    assert!(
        s["aborted"]
            .as_str()
            .unwrap()
            .starts_with(&format!("interrupted at step {steps} ")),
        "{s}"
    );
    assert!(mcap_messages(&out.join("run.mcap")) > 0);
}

#[test]
fn ctrl_c_stops_a_campaign_and_keeps_its_results_readable() {
    let d = dir("ctrlc_campaign");
    let scen = models().join("ch4_pose.toml").display().to_string();
    let c = write(
        &d,
        "c.toml",
        &format!("name = \"t\"\nscenario = {scen:?}\n[[cases]]\nname = \"long\"\nset = {{ duration = 2000.0 }}\n[[cases]]\nname = \"next\"\n"),
    );
    let out = d.join("out");
    let (o, took) = interrupt_when(
        &[
            "campaign".as_ref(),
            c.as_os_str(),
            "--jobs".as_ref(),
            "1".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ],
        &d,
        &out.join("long").join("run.mcap"),
    );
    eprintln!(
        "visync campaign: exit {:?} {took:?} after SIGINT",
        o.status.code()
    );
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let cases = r["cases"].as_array().unwrap();
    assert!(
        cases[0]["error"].as_str().unwrap().contains("interrupted"),
        "{r}"
    );
    assert!(
        cases[1]["error"].as_str().unwrap().contains("not run"),
        "{r}"
    );
    assert!(mcap_messages(&out.join("long").join("run.mcap")) > 0);
}

#[test]
fn ctrl_c_stops_a_region_of_attraction_sweep() {
    let d = dir("ctrlc_roa");
    let text = model_text("ch4_pose.toml").replace("duration = 5.0", "duration = 2000.0");
    let f = write(&d, "long.toml", &text);
    let out = d.join("out");
    let (o, took) = interrupt_when(
        &[
            "roa".as_ref(),
            f.as_os_str(),
            "--edge".as_ref(),
            "2,1".as_ref(),
            "--angles".as_ref(),
            "0,10".as_ref(),
            "--distances".as_ref(),
            "0".as_ref(),
            "--reconstruction".as_ref(),
            "image".as_ref(),
            "--directions".as_ref(),
            "1".as_ref(),
            "--jobs".as_ref(),
            "1".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ],
        &d,
        &out.join("cases"),
    );
    eprintln!(
        "visync roa: exit {:?} {took:?} after SIGINT",
        o.status.code()
    );
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stderr(&o).contains("interrupted"), "{}", stderr(&o));
    // No region is claimed from a partial sweep.
    assert!(!out.join("roa.json").exists());
}

/// Found by `scripts/fuzz` (campaign target): a seed count of 2³² was
/// collected into a list before the case limit was checked, aborting the
/// process on a 32 GiB allocation.
#[test]
fn a_huge_seed_count_is_refused_before_it_is_allocated() {
    let d = dir("seedcount");
    let scen = models().join("ch4_pose.toml").display().to_string();
    let c = write(
        &d,
        "c.toml",
        &format!(
            "name = \"t\"\nscenario = {scen:?}\n[[cases]]\nname = \"a\"\nseeds = 4294967296\n"
        ),
    );
    let o = visync(
        &["campaign".as_ref(), c.as_os_str(), "--list".as_ref()],
        &d,
        "seeds",
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("cases[0].seeds")
            && err.contains("4294967296")
            && err.contains("at most 10000 seeds"),
        "{err}"
    );
}
