//! What a `visync spawn` run lost, gathered over the grace period before it
//! aborts: every body whose liveliness token went and every agent process
//! that exited, so the reason names all of them, not only the first token
//! to go (design.md §9: abort reasons come from the coordinator's own
//! observations).

use std::collections::BTreeSet;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

#[derive(Default)]
pub struct Losses {
    /// Bodies whose liveliness token was deleted.
    tokens: BTreeSet<u32>,
    /// Agent processes seen exited: their bodies and status.
    exited: Vec<(Vec<u32>, ExitStatus)>,
    /// When the first loss was seen.
    since: Option<Instant>,
    /// Times every lost token came back (links broken, then reconnected).
    pub recovered: u32,
}

fn list(ids: &[u32]) -> String {
    let v: Vec<String> = ids.iter().map(u32::to_string).collect();
    match v.len() {
        1 => format!("body {}", v[0]),
        _ => format!("bodies {}", v.join(", ")),
    }
}

impl Losses {
    pub fn token_lost(&mut self, body: u32) {
        self.tokens.insert(body);
        self.since.get_or_insert_with(Instant::now);
    }

    /// A token declared again: when every lost one is back (and no
    /// process exited) the loss is over.
    pub fn token_back(&mut self, body: u32) {
        if self.tokens.remove(&body) && self.tokens.is_empty() && self.exited.is_empty() {
            self.since = None;
            self.recovered += 1;
        }
    }

    pub fn process_exited(&mut self, ids: Vec<u32>, status: ExitStatus) {
        if self.exited.iter().all(|(e, _)| e != &ids) {
            self.exited.push((ids, status));
            self.since.get_or_insert_with(Instant::now);
        }
    }

    pub fn any(&self) -> bool {
        self.since.is_some()
    }

    /// Time to abort: `grace` after a process exited (it is gone for good;
    /// its bodies' tokens follow within that time), `wait` after tokens
    /// went with no process known dead (a broken link: the Zenoh sessions
    /// reconnect and declare them again, design.md §9).
    pub fn due(&self, grace: Duration, wait: Duration) -> bool {
        let limit = if self.exited.is_empty() { wait } else { grace };
        self.since.is_some_and(|t| t.elapsed() > limit)
    }

    /// Every body lost, sorted (the exited processes' bodies included).
    pub fn bodies(&self) -> Vec<u32> {
        let mut all = self.tokens.clone();
        for (ids, _) in &self.exited {
            all.extend(ids);
        }
        all.into_iter().collect()
    }

    /// The abort reason: per agent process of `blocks` (empty when the
    /// agents were started by hand), the bodies it hosted and whether it
    /// exited or only its tokens went; `step` is the last complete step.
    pub fn describe(&self, blocks: &[Vec<u32>], step: &str) -> String {
        let mut parts = vec![];
        for (ids, st) in &self.exited {
            parts.push(format!(
                "the agent process of {} exited during the run ({st})",
                list(ids)
            ));
        }
        let mut rest: Vec<u32> = self
            .tokens
            .iter()
            .copied()
            .filter(|b| self.exited.iter().all(|(ids, _)| !ids.contains(b)))
            .collect();
        // A process whose tokens went hosted all of its bodies: name them
        // all, the tokens of the others may still be on their way.
        for ids in blocks {
            if ids.iter().any(|b| rest.contains(b)) {
                rest.retain(|b| !ids.contains(b));
                parts.push(format!(
                    "the agent process of {} disappeared (liveliness tokens lost)",
                    list(ids)
                ));
            }
        }
        if !rest.is_empty() {
            let who = match rest.len() {
                1 => "the agent hosting",
                _ => "the agents hosting",
            };
            parts.push(format!(
                "{who} {} disappeared (liveliness token{} lost)",
                list(&rest),
                if rest.len() == 1 { "" } else { "s" }
            ));
        }
        format!("{} after step {step}", parts.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    #[test]
    fn every_body_of_a_lost_process_is_named() {
        let blocks = vec![vec![1, 2, 3], vec![4, 5]];
        let mut l = Losses::default();
        assert!(!l.any() && !l.due(Duration::ZERO, Duration::ZERO));
        // One token of process 0 arrives first: only a link may be broken.
        l.token_lost(2);
        assert!(!l.due(Duration::ZERO, Duration::from_secs(60)));
        let r = l.describe(&blocks, "7");
        assert_eq!(
            r,
            "the agent process of bodies 1, 2, 3 disappeared (liveliness tokens lost) after step 7"
        );
        l.process_exited(vec![1, 2, 3], ExitStatus::from_raw(9));
        l.process_exited(vec![1, 2, 3], ExitStatus::from_raw(9));
        assert!(l.due(Duration::ZERO, Duration::from_secs(60)));
        // A dead process's tokens do not come back.
        l.token_back(2);
        assert!(l.any() && l.recovered == 0);
        let r = l.describe(&blocks, "7");
        assert!(
            r.starts_with("the agent process of bodies 1, 2, 3 exited during the run (signal: 9"),
            "{r}"
        );
        assert!(!r.contains("disappeared"), "{r}");
        assert_eq!(l.bodies(), vec![1, 2, 3]);
    }

    #[test]
    fn agents_started_by_hand_are_named_by_body() {
        let mut l = Losses::default();
        for b in [5, 1, 3] {
            l.token_lost(b);
        }
        assert_eq!(
            l.describe(&[], "none"),
            "the agents hosting bodies 1, 3, 5 disappeared (liveliness tokens lost) after step none"
        );
        // Reconnected: every token back, nothing lost.
        for b in [1, 3, 5] {
            assert!(l.any());
            l.token_back(b);
        }
        assert!(!l.any() && l.recovered == 1 && l.bodies().is_empty());
        let mut one = Losses::default();
        one.token_lost(4);
        assert!(one
            .describe(&[], "2")
            .starts_with("the agent hosting body 4 disappeared (liveliness token lost)"));
    }
}
