//! The pairs a batch runs: from a manifest (JSON or TOML: `[{source, target, gt?, out?,
//! landmarks? | source_landmarks? + target_landmarks?}]`),
//! from one source and a folder of targets, or from a `gen-pairs` folder. Each pair gets
//! a folder inside OUT, checked by the one output-path check
//! ([`stablescore_mesh::io::output_path`]): a manifest from elsewhere cannot write
//! outside OUT, and its errors name the manifest, the line and the pair.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Deserialize;

use crate::landmarks::LandmarkFiles;

/// The names of a `gen-pairs` index (`pairs.json`); other fields are not read here.
#[derive(Deserialize)]
struct PairsIndex {
    pairs: Vec<IndexedPair>,
}

#[derive(Deserialize)]
struct IndexedPair {
    name: String,
}

/// One manifest entry.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    source: PathBuf,
    target: PathBuf,
    #[serde(default)]
    gt: Option<PathBuf>,
    /// The pair's output folder (relative to OUT); also its name.
    #[serde(default, alias = "name")]
    out: Option<PathBuf>,
    /// Landmarks: one file of pairs, or one file per mesh (as `register`'s flags).
    #[serde(default)]
    landmarks: Option<PathBuf>,
    #[serde(default)]
    source_landmarks: Option<PathBuf>,
    #[serde(default)]
    target_landmarks: Option<PathBuf>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum ManifestFile {
    List(Vec<Entry>),
    Table { pairs: Vec<Entry> },
}

/// A pair to run, paths resolved.
#[derive(Clone, Debug)]
pub struct Pair {
    /// Its name in the summary (the output folder relative to OUT).
    pub name: String,
    pub source: PathBuf,
    pub target: PathBuf,
    /// Ground truth (`gt.txt`: a target vertex per source vertex), when given.
    pub gt: Option<PathBuf>,
    /// Its output folder, inside OUT.
    pub dir: PathBuf,
    /// Its landmark files, when the manifest names some.
    pub landmarks: LandmarkFiles,
}

/// Mesh file extensions that `--targets DIR` picks up (lower case).
pub const MESH_EXTENSIONS: [&str; 5] = ["obj", "off", "ply", "gltf", "glb"];

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into())
}

fn parent_name(p: &Path) -> String {
    p.parent()
        .and_then(|d| d.file_name())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// A folder name: characters other than letters, digits, `.`, `_`, `-` become `_`.
fn sanitize(s: &str) -> String {
    let t: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if t.is_empty() || t.chars().all(|c| c == '.') {
        "pair".into()
    } else {
        t
    }
}

/// A way to name a pair from its source and target paths.
type NameScheme = dyn Fn(&Path, &Path) -> String;

/// Default names: the first scheme under which all names differ (target stem; source and
/// target stems; with the target's folder), else numbered.
fn default_names(pairs: &[(PathBuf, PathBuf)]) -> Vec<String> {
    let schemes: [&NameScheme; 3] = [
        &|_s, t| stem(t),
        &|s, t| format!("{}__{}", stem(s), stem(t)),
        &|s, t| format!("{}__{}__{}", parent_name(t), stem(s), stem(t)),
    ];
    for scheme in schemes {
        let names: Vec<String> = pairs.iter().map(|(s, t)| sanitize(&scheme(s, t))).collect();
        let set: HashSet<&String> = names.iter().collect();
        if set.len() == names.len() {
            return names;
        }
    }
    pairs
        .iter()
        .enumerate()
        .map(|(k, (_, t))| sanitize(&format!("pair_{k:04}_{}", stem(t))))
        .collect()
}

/// Largest manifest read: a million pairs of long paths fit in 64 MiB.
const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// Reads a manifest (JSON or TOML by extension; other extensions: JSON, then TOML).
pub fn read_manifest(path: &Path, out: &Path) -> anyhow::Result<Vec<Pair>> {
    let bytes = stablescore_mesh::io::untrusted::read_regular_file(path, MAX_MANIFEST_BYTES)
        .map_err(|e| anyhow::anyhow!("cannot read manifest {}: {e}", path.display()))?;
    let text = String::from_utf8(bytes)
        .map_err(|_| anyhow::anyhow!("{}: the manifest is not UTF-8 text", path.display()))?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let parsed: ManifestFile = match ext.as_str() {
        "json" => serde_json::from_str(&text)
            .with_context(|| format!("{}: not a JSON manifest", path.display()))?,
        "toml" => toml::from_str(&text)
            .with_context(|| format!("{}: not a TOML manifest", path.display()))?,
        _ => match serde_json::from_str(&text) {
            Ok(m) => m,
            Err(_) => toml::from_str(&text).with_context(|| {
                format!("{}: neither a JSON nor a TOML manifest", path.display())
            })?,
        },
    };
    let entries = match parsed {
        ManifestFile::List(v) => v,
        ManifestFile::Table { pairs } => pairs,
    };
    let base = path.parent().unwrap_or(Path::new(""));
    let resolve = |p: &Path| {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            base.join(p)
        }
    };
    let st: Vec<(PathBuf, PathBuf)> = entries
        .iter()
        .map(|e| (resolve(&e.source), resolve(&e.target)))
        .collect();
    let names = default_names(&st);
    let mut pairs = Vec::new();
    for (k, e) in entries.iter().enumerate() {
        let (name, dir) = match &e.out {
            Some(o) => {
                let dir = stablescore_mesh::io::output_path(out, o).map_err(|why| {
                    anyhow::anyhow!(
                        "{}: {}pair {k}: out {why}; a manifest's out must be a folder inside --out",
                        path.display(),
                        manifest_line(&text, o)
                            .map(|l| format!("line {l}: "))
                            .unwrap_or_default()
                    )
                })?;
                (o.display().to_string(), dir)
            }
            None => {
                let dir = stablescore_mesh::io::output_path(out, Path::new(&names[k]))
                    .map_err(|why| anyhow::anyhow!("{}: pair {k}: {why}", path.display()))?;
                (names[k].clone(), dir)
            }
        };
        let landmarks = LandmarkFiles::from_paths(
            e.landmarks.clone(),
            e.source_landmarks.clone(),
            e.target_landmarks.clone(),
            &format!("{}: pair {k}", path.display()),
        )?
        .map(resolve);
        pairs.push(Pair {
            name,
            source: st[k].0.clone(),
            target: st[k].1.clone(),
            gt: e.gt.as_deref().map(resolve),
            dir,
            landmarks,
        });
    }
    Ok(pairs)
}

/// The 1-based line of `text` on which the manifest names `out` (as a JSON or TOML
/// string), for error messages.
fn manifest_line(text: &str, out: &Path) -> Option<usize> {
    let raw = out.to_string_lossy();
    let quoted = [
        serde_json::to_string(raw.as_ref()).unwrap_or_default(),
        format!("'{raw}'"),
    ];
    text.lines()
        .position(|l| {
            (l.contains("out") || l.contains("\"out\""))
                && quoted
                    .iter()
                    .any(|q| !q.is_empty() && l.contains(q.as_str()))
        })
        .map(|i| i + 1)
}

/// `--source S --targets DIR`: every mesh file of DIR (sorted), the source itself excluded.
pub fn folder_pairs(source: &Path, dir: &Path, out: &Path) -> anyhow::Result<Vec<Pair>> {
    let rd = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the targets folder {}", dir.display()))?;
    let src_canon = std::fs::canonicalize(source).ok();
    let mut targets = Vec::new();
    for e in rd {
        let p = e
            .with_context(|| format!("cannot list {}", dir.display()))?
            .path();
        let ext = p
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        if !p.is_file() || !MESH_EXTENSIONS.contains(&ext.as_str()) {
            continue;
        }
        if src_canon.is_some() && std::fs::canonicalize(&p).ok() == src_canon {
            continue;
        }
        targets.push(p);
    }
    targets.sort();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for t in &targets {
        *seen.entry(stem(t)).or_default() += 1;
    }
    targets
        .into_iter()
        .map(|t| -> anyhow::Result<Pair> {
            let name = if seen[&stem(&t)] > 1 {
                sanitize(
                    &t.file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default(),
                )
            } else {
                sanitize(&stem(&t))
            };
            Ok(Pair {
                dir: stablescore_mesh::io::output_path(out, Path::new(&name))
                    .map_err(anyhow::Error::msg)?,
                name,
                source: source.to_path_buf(),
                target: t,
                gt: None,
                landmarks: LandmarkFiles::None,
            })
        })
        .collect()
}

/// `--pairs DIR`: a gen-pairs folder (its `pairs.json`).
pub fn gen_pairs(dir: &Path, out: &Path) -> anyhow::Result<Vec<Pair>> {
    let index_path = dir.join("pairs.json");
    let text = stablescore_mesh::io::untrusted::read_text_file(
        &index_path,
        stablescore_mesh::io::untrusted::MAX_CONFIG_FILE_BYTES,
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "cannot read {} (run gen-pairs first): {e}",
            index_path.display()
        )
    })?;
    let index: PairsIndex = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a gen-pairs index", index_path.display()))?;
    index
        .pairs
        .iter()
        .map(|r| -> anyhow::Result<Pair> {
            // The index names sibling folders: a name that leaves DIR is refused.
            let pdir = stablescore_mesh::io::output_path(dir, Path::new(&r.name))
                .map_err(|why| anyhow::anyhow!("{}: pair {why}", index_path.display()))?;
            Ok(Pair {
                name: r.name.clone(),
                source: pdir.join("source.obj"),
                target: pdir.join("target.obj"),
                gt: Some(pdir.join("gt.txt")),
                dir: stablescore_mesh::io::output_path(out, Path::new(&sanitize(&r.name)))
                    .map_err(anyhow::Error::msg)?,
                landmarks: LandmarkFiles::None,
            })
        })
        .collect()
}
