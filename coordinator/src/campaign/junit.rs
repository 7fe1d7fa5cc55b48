//! `junit.xml`: one `<testcase>` per case (and per comparison). A failing
//! case carries one `<failure>` whose text lists every expectation that does
//! not hold with its expected and actual values; a case that could not run
//! carries an `<error>`.

use super::engine::{CaseResult, CompareResult};
use super::expect::{Status, Verdict};

/// Escape text for XML attributes and character data.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Characters XML 1.0 cannot carry at all.
            c if (c as u32) < 0x20 && !matches!(c, '\n' | '\r' | '\t') => out.push('?'),
            c => out.push(c),
        }
    }
    out
}

fn line(v: &Verdict) -> String {
    let tag = match v.status {
        Status::Fail => "FAILED",
        Status::NotAvailable => "NOT AVAILABLE",
        Status::Pass => "ok",
    };
    format!(
        "{tag}: {} [{}]: expected {}, actual {}",
        v.expectation, v.source, v.expected, v.actual
    )
}

fn testcase(
    out: &mut String,
    class: &str,
    name: &str,
    time: f64,
    error: Option<&str>,
    verdicts: &[Verdict],
    system_out: &str,
) {
    out.push_str(&format!(
        "    <testcase classname=\"{}\" name=\"{}\" time=\"{time:.3}\">\n",
        escape(class),
        escape(name)
    ));
    if let Some(e) = error {
        out.push_str(&format!(
            "      <error message=\"{}\" type=\"run\">{}</error>\n",
            escape(e),
            escape(e)
        ));
    }
    let bad: Vec<&Verdict> = verdicts
        .iter()
        .filter(|v| v.status != Status::Pass)
        .collect();
    if !bad.is_empty() {
        let message = if bad.len() == 1 {
            line(bad[0])
        } else {
            format!(
                "{} of {} expectations do not hold: {}",
                bad.len(),
                verdicts.len(),
                line(bad[0])
            )
        };
        let body: Vec<String> = verdicts.iter().map(line).collect();
        out.push_str(&format!(
            "      <failure message=\"{}\" type=\"expectation\">{}</failure>\n",
            escape(&message),
            escape(&body.join("\n"))
        ));
    }
    if !system_out.is_empty() {
        out.push_str(&format!(
            "      <system-out>{}</system-out>\n",
            escape(system_out)
        ));
    }
    out.push_str("    </testcase>\n");
}

pub fn write(campaign: &str, cases: &[CaseResult], compares: &[CompareResult]) -> String {
    let tests = cases.len() + compares.len();
    let errors = cases.iter().filter(|c| c.error.is_some()).count();
    let failures = cases
        .iter()
        .filter(|c| c.verdicts.iter().any(|v| v.status != Status::Pass))
        .count()
        + compares
            .iter()
            .filter(|c| c.verdict.status != Status::Pass)
            .count();
    let time: f64 = cases
        .iter()
        .filter_map(|c| c.summary.as_ref())
        .map(|s| s.wall_time_s)
        .sum();
    let mut out = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    out.push_str(&format!(
        "<testsuites name=\"{n}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"{errors}\" time=\"{time:.3}\">\n  \
         <testsuite name=\"{n}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"{errors}\" skipped=\"0\" time=\"{time:.3}\">\n",
        n = escape(campaign)
    ));
    for c in cases {
        let sys = c.summary.as_ref().map_or(String::new(), |s| {
            format!(
                "backend {}; output {}; l2_error_norm {}; final_state_sha256 {}",
                c.backend, c.dir, s.l2_error_norm, s.final_state_sha256
            )
        });
        testcase(
            &mut out,
            &format!("{campaign}.{}", c.group),
            &c.name,
            c.summary.as_ref().map_or(0.0, |s| s.wall_time_s),
            c.error.as_deref(),
            &c.verdicts,
            &sys,
        );
    }
    for c in compares {
        testcase(
            &mut out,
            &format!("{campaign}.compare"),
            &c.name,
            0.0,
            None,
            std::slice::from_ref(&c.verdict),
            "",
        );
    }
    out.push_str("  </testsuite>\n</testsuites>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_control_characters() {
        assert_eq!(
            escape("a<b & \"c\" 'd'>\u{1}"),
            "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;?"
        );
    }
}
