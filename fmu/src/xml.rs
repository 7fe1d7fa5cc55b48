//! `modelDescription.xml` from a variable table, and the GUID derived from it.

use crate::vars::{Causality, Table, UNITS};
use sha2::{Digest, Sha256};
use std::fmt::Write;

/// What an FMU description needs besides its variables.
pub struct Description<'a> {
    pub model_name: &'a str,
    pub model_identifier: &'a str,
    pub description: &'a str,
    pub table: &'a Table,
    /// `(start, stop, step)` of the default experiment.
    pub experiment: (f64, Option<f64>, f64),
}

/// Log categories the FMU knows (`fmi2SetDebugLogging`).
pub const LOG_CATEGORIES: &[(&str, &str)] = &[
    ("logEvents", "Instantiation, initialisation, state changes"),
    ("logStatusWarning", "Warnings"),
    (
        "logStatusDiscard",
        "Rejected values and steps (fmi2Discard)",
    ),
    ("logStatusError", "Errors (fmi2Error)"),
    ("logCalls", "Every FMI call"),
];

const GUID_PLACEHOLDER: &str = "{00000000-0000-0000-0000-000000000000}";

pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\t' => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// Shortest text that parses back to the same f64: `Display` (documented
/// as the shortest round-trip digits, never an exponent), with `.0` on
/// integers so an xs:double reads as one. Not `Debug`, whose text is no
/// contract, since the GUID is a digest of this rendering.
fn num(x: f64) -> String {
    let s = x.to_string();
    if s.bytes().all(|b| b.is_ascii_digit() || b == b'-') {
        s + ".0"
    } else {
        s
    }
}

fn render(d: &Description, guid: &str) -> String {
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<fmiModelDescription fmiVersion="2.0" modelName="{}" guid="{}" description="{}" generationTool="visync-fmu {}" variableNamingConvention="structured" numberOfEventIndicators="0">"#,
        escape(d.model_name),
        guid,
        escape(d.description),
        env!("CARGO_PKG_VERSION"),
    );
    let _ = writeln!(
        x,
        r#"  <CoSimulation modelIdentifier="{}" canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false"/>"#,
        escape(d.model_identifier)
    );
    x.push_str("  <UnitDefinitions>\n");
    for (u, base) in UNITS {
        let _ = writeln!(
            x,
            r#"    <Unit name="{}"><BaseUnit {base}/></Unit>"#,
            escape(u)
        );
    }
    x.push_str("  </UnitDefinitions>\n  <LogCategories>\n");
    for (name, desc) in LOG_CATEGORIES {
        let _ = writeln!(
            x,
            r#"    <Category name="{name}" description="{}"/>"#,
            escape(desc)
        );
    }
    x.push_str("  </LogCategories>\n");
    let (start, stop, step) = d.experiment;
    let _ = write!(x, r#"  <DefaultExperiment startTime="{}""#, num(start));
    if let Some(stop) = stop {
        let _ = write!(x, r#" stopTime="{}""#, num(stop));
    }
    let _ = writeln!(x, r#" stepSize="{}"/>"#, num(step));
    x.push_str("  <ModelVariables>\n");
    for (vr, v) in d.table.vars.iter().enumerate() {
        let _ = write!(
            x,
            r#"    <ScalarVariable name="{}" valueReference="{vr}" description="{}" causality="{}" variability="{}""#,
            escape(&v.name),
            escape(&v.description),
            v.causality.xml(),
            v.variability.xml(),
        );
        if let Some(i) = v.initial() {
            let _ = write!(x, r#" initial="{i}""#);
        }
        let _ = write!(x, ">\n      <{}", v.ty.xml());
        if let Some(u) = v.unit {
            let _ = write!(x, r#" unit="{}""#, escape(u));
        }
        if let Some(m) = v.min {
            let _ = write!(x, r#" min="{}""#, fmt_value(v.ty, m));
        }
        if let Some(m) = v.max {
            let _ = write!(x, r#" max="{}""#, fmt_value(v.ty, m));
        }
        if let Some(s) = v.start {
            let _ = write!(x, r#" start="{}""#, fmt_value(v.ty, s));
        }
        let _ = writeln!(x, "/>\n    </ScalarVariable>");
    }
    x.push_str("  </ModelVariables>\n  <ModelStructure>\n    <Outputs>\n");
    let outputs: Vec<usize> = d
        .table
        .vars
        .iter()
        .enumerate()
        .filter(|(_, v)| v.causality == Causality::Output)
        .map(|(i, _)| i + 1)
        .collect();
    for i in &outputs {
        let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
    }
    x.push_str("    </Outputs>\n    <InitialUnknowns>\n");
    for i in &outputs {
        let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
    }
    x.push_str("    </InitialUnknowns>\n  </ModelStructure>\n</fmiModelDescription>\n");
    x
}

fn fmt_value(ty: crate::vars::VarType, v: f64) -> String {
    match ty {
        crate::vars::VarType::Real => num(v),
        crate::vars::VarType::Integer => format!("{}", v as i64),
        crate::vars::VarType::Boolean => (if v != 0.0 { "true" } else { "false" }).into(),
    }
}

/// GUID: the SHA-256 of the description rendered with a zero GUID,
/// formatted as a UUID. Same table ⇒ same GUID; any change ⇒ a new one.
pub fn guid(d: &Description) -> String {
    let digest = Sha256::digest(render(d, GUID_PLACEHOLDER).as_bytes());
    let h = visync_core::summary::hex(&digest[..16]);
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &h[..8],
        &h[8..12],
        &h[12..16],
        &h[16..20],
        &h[20..32]
    )
}

/// The complete `modelDescription.xml` and its GUID.
pub fn model_description(d: &Description) -> (String, String) {
    let g = guid(d);
    (render(d, &g), g)
}

#[cfg(test)]
mod tests {
    use crate::{agent_description, network_description};
    use visync_core::Model;

    fn ch4() -> Model {
        let text = include_str!("../../models/ch4_pose.toml");
        Model::from_toml(text, "ch4_pose.toml").expect("valid")
    }

    #[test]
    fn numbers_render_by_display_and_round_trip() {
        use super::num;
        assert_eq!(num(5.0), "5.0");
        assert_eq!(num(-2.0), "-2.0");
        assert_eq!(num(0.001), "0.001");
        // Debug would write 1e-7: the rendering names no exponent.
        assert_eq!(num(1e-7), "0.0000001");
        for x in [
            0.1 + 0.2,
            std::f64::consts::FRAC_1_SQRT_2,
            -1e-12,
            123456.789,
            1e6,
        ] {
            assert_eq!(num(x).parse::<f64>().unwrap().to_bits(), x.to_bits(), "{x}");
        }
    }

    #[test]
    fn guid_is_deterministic_and_follows_the_content() {
        let (xml, g) = agent_description();
        assert_eq!(agent_description(), (xml.clone(), g.clone()));
        assert!(xml.contains(&format!("guid=\"{g}\"")));
        let mut m = ch4();
        let (_, g1) = network_description(&m);
        assert_ne!(g1, g);
        // Any change of the embedded scenario changes the GUID, even one
        // that leaves the variables as they are.
        m.edges[0].bias.x += 1.0;
        assert_ne!(network_description(&m).1, g1);
        m.edges[0].bias.x -= 1.0;
        assert_eq!(network_description(&m).1, g1);
    }

    #[test]
    fn description_lists_every_variable_once_with_its_value_reference() {
        let m = ch4();
        let (xml, _) = network_description(&m);
        let (t, _) = crate::network::table(&m);
        for (vr, v) in t.vars.iter().enumerate() {
            let tag = format!("name=\"{}\" valueReference=\"{vr}\"", v.name);
            assert_eq!(xml.matches(&tag).count(), 1, "{tag}");
        }
        assert!(xml.contains("name=\"body5.r[3]\""));
        assert!(xml.contains("stopTime=\"5.0\" stepSize=\"0.001\""));
        assert!(xml.contains("modelIdentifier=\"ch4_pose\""));
        assert!(xml.contains("canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"true\""));
    }
}
