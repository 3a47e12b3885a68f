//! Write previews of 2D training samples: two normal renders (and RGB), matches as lines.
//! Usage: cargo run --release -p stablescore-data-gen --example sample2d -- OUT_DIR [n] [size]
use stablescore_data_gen::TemplateModel;
use stablescore_data_gen::sampler2d::{SamplerConfig, TrainingSampler, sample_preview};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).cloned().unwrap_or("sample2d".into()));
    let n: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(4);
    let size: u32 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(512);
    std::fs::create_dir_all(&out)?;
    let m = TemplateModel::load()?;
    let s = TrainingSampler::new(
        &m,
        SamplerConfig {
            size,
            ..Default::default()
        },
    );
    for seed in 0..n {
        let t = std::time::Instant::now();
        let x = s.sample(seed);
        println!(
            "seed {seed}: {} matches, same camera {}, {:.0} ms",
            x.matches.len(),
            x.same_camera,
            t.elapsed().as_secs_f64() * 1e3
        );
        let lines: usize = std::env::var("LINES")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(300);
        sample_preview(&x, lines, std::env::var("NO_RGB").is_err())
            .save(out.join(format!("sample_{seed:03}.png")))?;
    }
    Ok(())
}
