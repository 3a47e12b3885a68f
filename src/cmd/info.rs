//! `stablescore info MESH`: counts, area, bounding box and topology diagnostics.

use std::path::PathBuf;

use super::common::InputArgs;
use stablescore_mesh::clean;

#[derive(clap::Args)]
pub struct Args {
    /// Mesh file (obj, off, ply, gltf, glb).
    pub mesh: PathBuf,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mesh = args.inputs.load_or_say(&args.mesh)?;
    let report = clean::topology_report(&mesh);
    let (lo, hi) = mesh.bounding_box();
    let area = mesh.area();
    let boundary_lengths: Vec<usize> = report.boundary_loops.iter().map(|l| l.len()).collect();
    if args.json {
        let j = serde_json::json!({
            "file": args.mesh.display().to_string(),
            "vertices": mesh.n_vertices(),
            "faces": mesh.n_faces(),
            "area": area,
            "bbox_min": [lo.x, lo.y, lo.z],
            "bbox_max": [hi.x, hi.y, hi.z],
            "components": report.n_components,
            "boundary_loops": boundary_lengths,
            "non_manifold_edges": report.non_manifold_edges.len(),
            "degenerate_faces": report.degenerate_faces,
            "duplicate_faces": report.duplicate_faces,
            "unreferenced_vertices": report.unreferenced_vertices,
            "has_uv": mesh.uv.is_some(),
            "has_color": mesh.color.is_some(),
            "has_texture": mesh.texture.is_some(),
            "has_skin": mesh.skin.is_some(),
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("file:                  {}", args.mesh.display());
    println!("vertices:              {}", mesh.n_vertices());
    println!("faces:                 {}", mesh.n_faces());
    println!("area:                  {area:.6}");
    println!(
        "bbox min:              [{:.6}, {:.6}, {:.6}]",
        lo.x, lo.y, lo.z
    );
    println!(
        "bbox max:              [{:.6}, {:.6}, {:.6}]",
        hi.x, hi.y, hi.z
    );
    println!("bbox diagonal:         {:.6}", (hi - lo).length());
    println!("components:            {}", report.n_components);
    println!(
        "boundary loops:        {} {:?}",
        boundary_lengths.len(),
        boundary_lengths
    );
    println!("non-manifold edges:    {}", report.non_manifold_edges.len());
    println!("degenerate faces:      {}", report.degenerate_faces);
    println!("duplicate faces:       {}", report.duplicate_faces);
    println!("unreferenced vertices: {}", report.unreferenced_vertices);
    let attrs: Vec<&str> = [
        (mesh.uv.is_some(), "uv"),
        (mesh.color.is_some(), "vertex colours"),
        (mesh.texture.is_some(), "texture"),
        (mesh.skin.is_some(), "skin"),
    ]
    .iter()
    .filter(|(has, _)| *has)
    .map(|(_, n)| *n)
    .collect();
    println!(
        "attributes:            {}",
        if attrs.is_empty() {
            "none".to_string()
        } else {
            attrs.join(", ")
        }
    );
    Ok(())
}
