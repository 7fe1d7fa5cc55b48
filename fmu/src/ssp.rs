//! SSP 1.0 export of a scenario: one body FMU per body (component
//! `body<id>`, its FMU in `resources/body<id>.fmu`), one connection per
//! pose component the visibility graph carries (body j's `p`, `R` into
//! `target[j].p`, `target[j].R` of every body that sees j), and the
//! scenario's default experiment.

use crate::body::{self, BODY_RESOURCE};
use crate::network::SCENARIO_RESOURCE;
use crate::package::{create_parent, fmu_bytes, FmuFiles};
use crate::vars::{Causality, Table};
use crate::xml::escape;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;
use visync_core::Model;

/// Component name of body `i`: `body<id>`.
pub fn component(model: &Model, i: usize) -> String {
    format!("body{}", model.bodies[i].id)
}

/// Variables of a body FMU listed as SSD connectors: the pose inputs, and
/// the outputs a result needs (true pose, rotation vector, estimates).
fn connectors(t: &Table) -> impl Iterator<Item = &crate::vars::Var> {
    t.vars.iter().filter(|v| match v.causality {
        Causality::Input => !v.name.ends_with(".dropped"),
        Causality::Output => {
            v.name.starts_with("p[")
                || v.name.starts_with("R[")
                || v.name.starts_with("r[")
                || v.name.contains(".estimate.")
        }
        Causality::Parameter => false,
    })
}

/// The pose components one edge carries, as `(output, input of the observer)`.
fn pose_names(target_id: u32) -> Vec<(String, String)> {
    let mut v = vec![];
    for c in 1..=3 {
        v.push((format!("p[{c}]"), format!("target[{target_id}].p[{c}]")));
    }
    for a in 1..=3 {
        for b in 1..=3 {
            v.push((
                format!("R[{a},{b}]"),
                format!("target[{target_id}].R[{a},{b}]"),
            ));
        }
    }
    v
}

/// `SystemStructure.ssd` of a validated scenario.
pub fn ssd(model: &Model) -> String {
    let mut x = String::new();
    let name = escape(&model.name);
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="{name}" generationTool="visync-fmu {}">"#,
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        x,
        r#"  <ssd:System name="{name}" description="visync scenario '{name}': one FMU per body, wired by the visibility graph (h = {} s)">"#,
        model.h
    );
    x.push_str("    <ssd:Elements>\n");
    for i in 0..model.bodies.len() {
        let c = component(model, i);
        let _ = writeln!(
            x,
            r#"      <ssd:Component name="{c}" type="application/x-fmu-sharedlibrary" source="resources/{c}.fmu">"#
        );
        x.push_str("        <ssd:Connectors>\n");
        let (t, _) = body::table(model, i);
        for v in connectors(&t) {
            let _ = writeln!(
                x,
                r#"          <ssd:Connector name="{}" kind="{}"><ssc:{}/></ssd:Connector>"#,
                escape(&v.name),
                v.causality.xml(),
                v.ty.xml()
            );
        }
        x.push_str("        </ssd:Connectors>\n      </ssd:Component>\n");
    }
    x.push_str("    </ssd:Elements>\n    <ssd:Connections>\n");
    for e in &model.edges {
        let (obs, tgt) = (component(model, e.observer), component(model, e.target));
        for (out, inp) in pose_names(model.bodies[e.target].id) {
            let _ = writeln!(
                x,
                r#"      <ssd:Connection startElement="{tgt}" startConnector="{out}" endElement="{obs}" endConnector="{inp}"/>"#
            );
        }
    }
    x.push_str("    </ssd:Connections>\n  </ssd:System>\n");
    // SSP 1.0 has no step size: it is the FMUs' DefaultExperiment stepSize
    // (the scenario's h, the only step a body FMU takes).
    let _ = writeln!(
        x,
        r#"  <ssd:DefaultExperiment startTime="0.0" stopTime="{:?}"/>"#,
        model.time(model.steps)
    );
    x.push_str("</ssd:SystemStructureDescription>\n");
    x
}

/// Body `i`'s FMU: the shared library, the scenario and the body id.
pub fn body_fmu(
    model: &Model,
    i: usize,
    scenario_text: &[u8],
    library: &[u8],
) -> std::io::Result<Vec<u8>> {
    let (xml, _) = body::description(model, i);
    fmu_bytes(&FmuFiles {
        model_identifier: &body::body_identifier(model, i),
        model_description: &xml,
        library,
        resources: vec![
            (SCENARIO_RESOURCE.into(), scenario_text.to_vec()),
            (
                BODY_RESOURCE.into(),
                format!("{}\n", model.bodies[i].id).into_bytes(),
            ),
        ],
    })
}

/// Write the `.ssp` archive: `SystemStructure.ssd` and `resources/body<id>.fmu`.
pub fn write_ssp(
    out: &Path,
    model: &Model,
    scenario_text: &[u8],
    library: &[u8],
) -> std::io::Result<()> {
    create_parent(out)?;
    let mut zip = zip::ZipWriter::new(std::fs::File::create(out)?);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    let io = |e: zip::result::ZipError| std::io::Error::other(e.to_string());
    zip.start_file("SystemStructure.ssd", opts).map_err(io)?;
    zip.write_all(ssd(model).as_bytes())?;
    zip.add_directory("resources/", opts).map_err(io)?;
    for i in 0..model.bodies.len() {
        let fmu = body_fmu(model, i, scenario_text, library)?;
        // Already deflated inside: store it.
        let stored = opts.compression_method(zip::CompressionMethod::Stored);
        zip.start_file(format!("resources/{}.fmu", component(model, i)), stored)
            .map_err(io)?;
        zip.write_all(&fmu)?;
    }
    zip.finish().map_err(io)?;
    Ok(())
}
