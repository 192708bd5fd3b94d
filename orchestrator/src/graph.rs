//! `orchestrator graph`: the station's data-flow graph, checked (loading the station checks it),
//! printed, and written as Graphviz DOT and as SVG. The SVG is laid out by `layout-rs`, a
//! Graphviz-style layered layout in Rust, so no system Graphviz is needed; the DOT file renders
//! the same graph with Graphviz's `dot -Tsvg` where that is installed.

use anyhow::{Context, anyhow};
use layout::backends::svg::SVGWriter;
use layout::gv::{DotParser, GraphBuilder};
use station_config::Graph;
use std::path::{Path, PathBuf};

pub fn graph(
    station_path: &Path,
    overlay: Option<&Path>,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    let station = station_service::load_station(station_path, overlay)?;
    let graph = Graph::of(&station);
    print!("{}", graph.to_text());
    let dot = graph.to_dot(&station.name);
    let svg = render_svg(&dot)?;
    let base: PathBuf = match out {
        Some(o) => o.to_path_buf(),
        None => station.path.with_extension("graph"),
    };
    let dot_path = base.with_extension("dot");
    let svg_path = base.with_extension("svg");
    std::fs::write(&dot_path, &dot).with_context(|| format!("writing {}", dot_path.display()))?;
    std::fs::write(&svg_path, &svg).with_context(|| format!("writing {}", svg_path.display()))?;
    println!("wrote {} and {}", dot_path.display(), svg_path.display());
    Ok(())
}

/// DOT text to an SVG picture.
pub fn render_svg(dot: &str) -> anyhow::Result<String> {
    let mut parser = DotParser::new(dot);
    let parsed = parser
        .process()
        .map_err(|e| anyhow!("the graph's DOT text does not parse: {e}"))?;
    let mut builder = GraphBuilder::new();
    builder.visit_graph(&parsed);
    let mut visual = builder.get();
    let mut svg = SVGWriter::new();
    visual.do_it(false, false, false, &mut svg);
    Ok(svg.finalize())
}
