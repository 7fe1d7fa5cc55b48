//! The fuzzing harness every crate's fuzz tests include (`#[path]`): a
//! proptest runner with a fixed seed and budget in CI, open-ended under
//! `scripts/fuzz`, and the replay of the saved failing inputs.
//!
//! Environment (set by `scripts/fuzz`; CI sets none):
//! - `VISYNC_FUZZ_CASES`: inputs per target (default: the target's budget);
//! - `VISYNC_FUZZ_SEED`: the generator's seed (default fixed);
//! - `VISYNC_FUZZ_SAVE`: save the (shrunk) failing input to `tests/corpus/<target>/`;
//! - `VISYNC_FUZZ_TIMEOUT_S`: an input not answered within this is a hang.
//!
//! A check returns `Err(why)` for a property violation; a panic is one too.

#![allow(dead_code)]

use proptest::strategy::Strategy;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};
use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::sync::Arc;

/// The fixed CI seed.
pub const SEED: u64 = 0x7669_7379_6e63_0016;

pub type Check = Arc<dyn Fn(&[u8]) -> Result<(), String> + Send + Sync>;

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// `tests/corpus/<target>/` of the repository.
pub fn corpus_dir(target: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("tests")
        .join("corpus")
        .join(target)
}

/// Run `check` on `input`: a panic becomes an error, and under
/// `VISYNC_FUZZ_TIMEOUT_S` so does an input that is not answered in time.
pub fn guarded(check: &Check, input: &[u8]) -> Result<(), String> {
    let run = |check: &Check, input: &[u8]| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(input))).unwrap_or_else(
            |p| {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                Err(format!("panicked: {msg}"))
            },
        )
    };
    match env_u64("VISYNC_FUZZ_TIMEOUT_S") {
        None => run(check, input),
        Some(s) => {
            let (tx, rx) = std::sync::mpsc::channel();
            let (c, i) = (check.clone(), input.to_vec());
            std::thread::spawn(move || {
                let _ = tx.send(run(&c, &i));
            });
            rx.recv_timeout(std::time::Duration::from_secs(s))
                .unwrap_or_else(|_| Err(format!("no answer within {s} s: a hang")))
        }
    }
}

/// Fuzz `target`: `budget` inputs from `strategy`, each through `check`.
/// Panics with the shrunk failing input; returns the number of inputs.
pub fn fuzz<S>(target: &str, budget: u32, strategy: S, check: Check) -> usize
where
    S: Strategy<Value = Vec<u8>>,
{
    let cases = env_u64("VISYNC_FUZZ_CASES").map_or(budget, |c| c as u32);
    let seed = env_u64("VISYNC_FUZZ_SEED").unwrap_or(SEED);
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key));
    // Under `scripts/fuzz` the input being checked is also on disk, so an
    // input that kills the process (an allocation abort, a stack overflow)
    // is not lost: the script moves it into the corpus.
    let inflight = std::env::var_os("VISYNC_FUZZ_SAVE").map(|_| inflight_path(target));
    let result = runner.run(&strategy, |v| {
        if let Some(p) = &inflight {
            let _ = std::fs::write(p, &v);
        }
        guarded(&check, &v).map_err(TestCaseError::fail)
    });
    if let Some(p) = &inflight {
        let _ = std::fs::remove_file(p);
    }
    eprintln!("fuzz {target}: {cases} inputs, seed {seed}");
    match result {
        Ok(()) => {}
        Err(TestError::Fail(why, input)) => {
            let saved = save(target, &input);
            panic!(
                "fuzz {target} (seed {seed}): {why}{saved}\ninput:\n{}",
                String::from_utf8_lossy(&input)
            );
        }
        Err(TestError::Abort(why)) => panic!("fuzz {target}: aborted: {why}"),
    }
    cases as usize
}

/// Where the input under check is kept while `scripts/fuzz` runs `target`.
pub fn inflight_path(target: &str) -> PathBuf {
    corpus_dir(target).with_file_name(format!(".inflight-{target}"))
}

fn save(target: &str, input: &[u8]) -> String {
    if std::env::var_os("VISYNC_FUZZ_SAVE").is_none() {
        return String::new();
    }
    let mut h = std::collections::hash_map::DefaultHasher::new();
    input.hash(&mut h);
    let dir = corpus_dir(target);
    let path = dir.join(format!("{:016x}", h.finish()));
    match std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(&path, input)) {
        Ok(()) => format!("\nsaved to {}", path.display()),
        Err(e) => format!("\n(could not save to {}: {e})", path.display()),
    }
}

/// Every saved input of `target` must now pass `check`; returns how many.
pub fn replay(target: &str, check: Check) -> usize {
    let Ok(entries) = std::fs::read_dir(corpus_dir(target)) else {
        return 0;
    };
    let mut n = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        if !path.is_file() {
            continue;
        }
        let input = std::fs::read(&path).unwrap();
        if let Err(why) = guarded(&check, &input) {
            panic!("corpus {}: {why}", path.display());
        }
        n += 1;
    }
    n
}

// ------------------------------------------------------------ mutations

/// Values a careless or hostile user writes where a number (or any value) goes.
pub const HOSTILE: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-308",
    "0",
    "-0.0",
    "1e6",
    "1.0000001e6",
    "1e7",
    "1e-9",
    "1e-10",
    "9223372036854775807",
    "-9223372036854775808",
    "4294967296",
    "-1",
    "1",
    "\"junk\"",
    "\"\"",
    "[]",
    "{}",
    "[1.0, 2.0]",
    "[1.0, 2.0, 3.0, 4.0]",
    "true",
    "{ c = 1e308 }",
    "{ sin = [[1e6, 1e6]] }",
    "[[0.0, 0.0, 0.0]]",
    "\"../../x\"",
    "\"/tmp/x\"",
    "1979-05-27T07:32:00Z",
];

/// One edit of a seed text.
#[derive(Debug, Clone)]
pub enum Mutation {
    /// Replace the n-th value token (number, string, boolean) by a hostile value.
    Value(usize, usize),
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    /// Insert raw bytes at a relative position (per mille of the length).
    Insert(u16, Vec<u8>),
    Truncate(u16),
}

pub fn mutation() -> impl Strategy<Value = Mutation> {
    use proptest::prelude::*;
    prop_oneof![
        4 => (any::<usize>(), 0..HOSTILE.len()).prop_map(|(n, v)| Mutation::Value(n, v)),
        1 => any::<usize>().prop_map(Mutation::DeleteLine),
        1 => any::<usize>().prop_map(Mutation::DuplicateLine),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        1 => (0u16..1000, proptest::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(p, b)| Mutation::Insert(p, b)),
        1 => (0u16..1000).prop_map(Mutation::Truncate),
    ]
}

/// Byte ranges of value tokens: after `=`, `[`, `,` or `{` (TOML and JSON alike).
fn value_tokens(text: &[u8]) -> Vec<(usize, usize)> {
    let mut out = vec![];
    let mut i = 0;
    let mut prev = b'\n';
    while i < text.len() {
        let c = text[i];
        if matches!(prev, b'=' | b'[' | b',' | b'{' | b':') && !c.is_ascii_whitespace() {
            let start = i;
            if c == b'"' {
                i += 1;
                while i < text.len() && text[i] != b'"' && text[i] != b'\n' {
                    i += 1;
                }
                i = (i + 1).min(text.len());
            } else if c.is_ascii_alphanumeric() || matches!(c, b'-' | b'+' | b'.') {
                while i < text.len()
                    && (text[i].is_ascii_alphanumeric()
                        || matches!(text[i], b'-' | b'+' | b'.' | b'_'))
                {
                    i += 1;
                }
            }
            if i > start {
                out.push((start, i));
                prev = text[i - 1];
                continue;
            }
        }
        if !c.is_ascii_whitespace() {
            prev = c;
        }
        i += 1;
    }
    out
}

/// Mutated seeds: one of `seeds` with up to `max_edits` edits.
pub fn mutated(
    seeds: &'static [&'static [u8]],
    max_edits: usize,
) -> impl Strategy<Value = Vec<u8>> {
    (
        0..seeds.len(),
        proptest::collection::vec(mutation(), 1..=max_edits),
    )
        .prop_map(move |(k, edits)| mutate(seeds[k], &edits))
}

/// A seed text with the edits applied in order.
pub fn mutate(seed: &[u8], edits: &[Mutation]) -> Vec<u8> {
    let mut t = seed.to_vec();
    for m in edits {
        match m {
            Mutation::Value(n, v) => {
                let toks = value_tokens(&t);
                if !toks.is_empty() {
                    let (a, b) = toks[n % toks.len()];
                    t.splice(a..b, HOSTILE[*v].bytes());
                }
            }
            Mutation::DeleteLine(n) | Mutation::DuplicateLine(n) => {
                let mut lines: Vec<Vec<u8>> =
                    t.split(|c| *c == b'\n').map(|l| l.to_vec()).collect();
                let k = n % lines.len();
                if matches!(m, Mutation::DeleteLine(_)) {
                    lines.remove(k);
                } else {
                    let l = lines[k].clone();
                    lines.insert(k, l);
                }
                t = lines.join(&b'\n');
            }
            Mutation::SwapLines(a, b) => {
                let mut lines: Vec<Vec<u8>> =
                    t.split(|c| *c == b'\n').map(|l| l.to_vec()).collect();
                let n = lines.len();
                lines.swap(a % n, b % n);
                t = lines.join(&b'\n');
            }
            Mutation::Insert(p, bytes) => {
                let at = t.len() * *p as usize / 1000;
                t.splice(at..at, bytes.iter().copied());
            }
            Mutation::Truncate(p) => {
                t.truncate(t.len() * *p as usize / 1000);
            }
        }
    }
    t
}
