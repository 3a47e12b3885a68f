//! Mutations shared by the fuzz harnesses (`crates/mesh/tests/fuzz_readers.rs`, the
//! config fuzzers of `crates/register` and `crates/train`, which include this file by
//! path): a deterministic xorshift generator, byte- and line-level mutations and
//! number replacement (huge, negative, NaN, inf, malformed).
#![allow(dead_code)]

// ---------------------------------------------------------------------------------
// Deterministic random numbers (xorshift64*).

pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

// ---------------------------------------------------------------------------------
// Mutations.

pub const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "-0",
    "1",
    "2",
    "3",
    "255",
    "65535",
    "65536",
    "16777216",
    "67108863",
    "2147483647",
    "-2147483648",
    "4294967295",
    "4294967296",
    "1000000000",
    "18446744073709551615",
    "99999999999999999999999",
    "1e309",
    "-1e309",
    "1e-320",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "0.5",
    "1.5e3",
    "0x10",
    "",
    "-",
    ".",
    "1/2/3",
    "//",
];

/// Byte ranges of the numbers in `data` (runs of `[0-9.eE+-]` holding a digit).
pub fn number_spans(data: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    let numeric = |b: u8| b.is_ascii_digit() || matches!(b, b'.' | b'-' | b'+' | b'e' | b'E');
    while i < data.len() {
        if numeric(data[i]) && (i == 0 || !data[i - 1].is_ascii_alphanumeric()) {
            let start = i;
            while i < data.len() && numeric(data[i]) {
                i += 1;
            }
            if data[start..i].iter().any(u8::is_ascii_digit) {
                spans.push((start, i));
            }
        } else {
            i += 1;
        }
    }
    spans
}

pub fn lines_of(data: &[u8]) -> Vec<Vec<u8>> {
    data.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect()
}

pub fn join_lines(lines: &[Vec<u8>]) -> Vec<u8> {
    lines.join(&b'\n')
}

/// One mutation of `data`; `text` enables the line-based ones.
pub fn mutate_once(rng: &mut Rng, data: &mut Vec<u8>, text: bool) -> String {
    let len = data.len();
    let kind = rng.below(if text { 12 } else { 8 });
    match kind {
        0 => {
            let at = rng.below(len + 1);
            data.truncate(at);
            format!("truncate at {at}")
        }
        1 => {
            let n = 1 + rng.below(8);
            for _ in 0..n {
                if !data.is_empty() {
                    let at = rng.below(data.len());
                    data[at] ^= 1 << rng.below(8);
                }
            }
            format!("flip {n} bits")
        }
        2 => {
            let at = rng.below(len + 1);
            let n = 1 + rng.below(16);
            let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
            data.splice(at..at, bytes);
            format!("insert {n} random bytes at {at}")
        }
        3 => {
            let at = rng.below(len + 1);
            let n = rng.below(64).min(len - at);
            data.drain(at..at + n);
            format!("delete {n} bytes at {at}")
        }
        4 => {
            let at = rng.below(len + 1);
            let n = rng.below(256).min(len - at);
            let copy = data[at..at + n].to_vec();
            let to = rng.below(data.len() + 1);
            data.splice(to..to, copy);
            format!("duplicate {n} bytes from {at} to {to}")
        }
        5 => {
            // Overwrite a 4-byte little-endian word (binary headers and counts).
            if len >= 4 {
                let at = rng.below(len - 3);
                let word: u32 = *rng.pick(&[
                    0,
                    1,
                    0xFFFF_FFFF,
                    0x7FFF_FFFF,
                    0x8000_0000,
                    1_000_000_000,
                    0x7FC0_0000, // f32 NaN
                    0x7F80_0000, // f32 inf
                    65535,
                ]);
                data[at..at + 4].copy_from_slice(&word.to_le_bytes());
                format!("word {word:#x} at {at}")
            } else {
                data.clear();
                "clear".into()
            }
        }
        6..=8 => {
            let spans = number_spans(data);
            if spans.is_empty() {
                return "no number".into();
            }
            let (a, b) = *rng.pick(&spans);
            let with = *rng.pick(NUMBERS);
            data.splice(a..b, with.bytes());
            format!("number at {a} -> '{with}'")
        }
        9 => {
            let mut lines = lines_of(data);
            let i = rng.below(lines.len());
            let n = 1 + rng.below(4);
            for _ in 0..n {
                lines.insert(i, lines[i].clone());
            }
            *data = join_lines(&lines);
            format!("duplicate line {i} x{n}")
        }
        10 => {
            let mut lines = lines_of(data);
            let i = rng.below(lines.len());
            let n = (1 + rng.below(3)).min(lines.len() - i);
            lines.drain(i..i + n);
            *data = join_lines(&lines);
            format!("delete {n} lines at {i}")
        }
        _ => {
            let mut lines = lines_of(data);
            let (i, j) = (rng.below(lines.len()), rng.below(lines.len()));
            lines.swap(i, j);
            *data = join_lines(&lines);
            format!("swap lines {i} {j}")
        }
    }
}

/// A mutated copy of `seed` (1-4 mutations), or random bytes (1 case in 16).
pub fn mutate(rng: &mut Rng, seed: &[u8], text: bool) -> (Vec<u8>, String) {
    if rng.below(16) == 0 {
        let n = rng.below(512);
        let mut data: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
        if rng.below(2) == 0 && seed.len() >= 4 {
            data.splice(0..0, seed[..4].iter().copied()); // keep the magic
        }
        return (data, format!("{n} random bytes"));
    }
    let mut data = seed.to_vec();
    let n = 1 + rng.below(4);
    let what: Vec<String> = (0..n).map(|_| mutate_once(rng, &mut data, text)).collect();
    (data, what.join(", "))
}

/// TOML values that are the wrong type, out of range or malformed.
pub const TOML_VALUES: &[&str] = &[
    "0",
    "-1",
    "-0.0",
    "1e309",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "4294967296",
    "1000000000",
    "0.000000001",
    "true",
    "\"\"",
    "\"text\"",
    "'unterminated",
    "[]",
    "[1, 2, 3]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "0x7fffffff",
    "0o777",
    "0b1",
    "1_000",
    "",
];

/// A TOML-aware mutation: replace the value of a `key = value` line, rename a key,
/// duplicate a table header, nest arrays deeply, or add an unknown section.
pub fn mutate_toml(rng: &mut Rng, seed: &[u8]) -> (Vec<u8>, String) {
    let mut lines = lines_of(seed);
    let n = 1 + rng.below(3);
    let mut what = Vec::new();
    for _ in 0..n {
        let kv: Vec<(usize, usize)> = (0..lines.len())
            .filter(|&i| !lines[i].starts_with(b"#"))
            .filter_map(|i| Some((i, lines[i].iter().position(|&b| b == b'=')?)))
            .collect();
        match rng.below(6) {
            0..=2 if !kv.is_empty() => {
                let (i, eq) = *rng.pick(&kv);
                let value = *rng.pick(TOML_VALUES);
                let mut line = lines[i][..=eq].to_vec();
                line.push(b' ');
                line.extend_from_slice(value.as_bytes());
                lines[i] = line;
                what.push(format!("line {i} value -> {value}"));
            }
            3 if !kv.is_empty() => {
                let (i, _) = *rng.pick(&kv);
                lines[i].insert(0, b'x');
                what.push(format!("rename key on line {i}"));
            }
            4 => {
                let depth = 1 + rng.below(3000);
                let mut line = b"deep = ".to_vec();
                line.extend(std::iter::repeat_n(b'[', depth));
                line.extend(std::iter::repeat_n(b']', depth));
                let at = rng.below(lines.len() + 1);
                lines.insert(at, line);
                what.push(format!("arrays nested {depth} deep at line {at}"));
            }
            _ => {
                let headers: Vec<usize> = (0..lines.len())
                    .filter(|&i| lines[i].starts_with(b"["))
                    .collect();
                if let Some(&h) = headers.get(rng.below(headers.len().max(1))) {
                    let copy = lines[h].clone();
                    lines.push(copy);
                    what.push(format!("duplicate table header of line {h}"));
                } else {
                    lines.push(b"[unknown_section]\nkey = 1".to_vec());
                    what.push("unknown section".into());
                }
            }
        }
    }
    (join_lines(&lines), what.join(", "))
}

/// Path and URI values that try to leave a folder, name a device, or are malformed:
/// for `uri` fields of glTF files and `out` fields of batch manifests. `{abs}` is
/// replaced by an absolute path outside the folder under test.
pub const HOSTILE_PATHS: &[&str] = &[
    "/dev/zero",
    "/dev/urandom",
    "/proc/self/mem",
    "/etc/passwd",
    "{abs}",
    "file://{abs}",
    "file:///dev/zero",
    "http://example.com/x.png",
    "../secret.png",
    "../secret.bin",
    "../../../../../../../../dev/zero",
    "%2e%2e/secret.png",
    "%2E%2E%2Fsecret.bin",
    "..%2fsecret.png",
    "..%5csecret.png",
    "%2e%2e%5c%2e%2e%5csecret.png",
    "sub/../../secret.png",
    "./../secret.png",
    "....//secret.png",
    "..\\secret.png",
    "C:\\secret.png",
    "c:secret.png",
    "\\\\server\\share\\secret.png",
    "//server/share/secret.png",
    "%2fdev%2fzero",
    "link_out.png",
    "link_out_dir/secret.png",
    "fifo.png",
    "a_dir",
    ".",
    "..",
    "",
    "%",
    "%zz",
    "%00",
    "sub/../seed.bin",
    "seed.bin",
    "tex.png",
];

/// `HOSTILE_PATHS` entry `k` with `{abs}` filled in, sometimes percent-encoded further
/// or with a `./` prefix.
pub fn hostile_path(rng: &mut Rng, abs: &str) -> String {
    let base = rng.pick(HOSTILE_PATHS).replace("{abs}", abs);
    match rng.below(6) {
        0 => format!("./{base}"),
        1 => base.replace('.', "%2e"),
        2 => base.replace('/', "%2F"),
        _ => base,
    }
}

/// Tells whether a file was read since [`ReadWatch::arm`]: its access time is set before
/// its modification time, so the next read moves it (Linux `relatime` and `strictatime`
/// both do). [`ReadWatch::new`] checks that the file system does, and says so when it
/// does not (then `was_read` is always false and the callers' content checks remain).
pub struct ReadWatch {
    path: std::path::PathBuf,
    pub works: bool,
}

impl ReadWatch {
    pub fn new(path: &std::path::Path) -> Self {
        let mut w = ReadWatch {
            path: path.to_path_buf(),
            works: true,
        };
        w.arm();
        let _ = std::fs::read(path);
        w.works = w.was_read();
        if !w.works {
            eprintln!(
                "ReadWatch: reading {} does not change its access time here (noatime?): reads are checked by content only",
                path.display()
            );
        }
        w.arm();
        w
    }

    /// Access time one hour before the modification time.
    pub fn arm(&self) {
        let now = std::time::SystemTime::now();
        let times = std::fs::FileTimes::new()
            .set_accessed(now - std::time::Duration::from_secs(7200))
            .set_modified(now - std::time::Duration::from_secs(3600));
        if let Ok(f) = std::fs::File::options().write(true).open(&self.path) {
            let _ = f.set_times(times);
        }
    }

    /// Whether the file was read since the last [`arm`](Self::arm).
    pub fn was_read(&self) -> bool {
        let Ok(m) = std::fs::metadata(&self.path) else {
            return false;
        };
        match (m.accessed(), m.modified()) {
            (Ok(a), Ok(md)) => a > md,
            _ => false,
        }
    }
}

// ---------------------------------------------------------------------------------
// Running the cases.

/// The value of the environment variable `name` (`STABLESCORE_FUZZ_CASES`,
/// `STABLESCORE_FUZZ_SEED`), or `default` when it is unset or does not parse.
pub fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// The number of cases and the seed of a run: `STABLESCORE_FUZZ_CASES` and
/// `STABLESCORE_FUZZ_SEED`, or the defaults.
pub fn cases_and_seed(cases: usize, seed: u64) -> (usize, u64) {
    (
        env_or("STABLESCORE_FUZZ_CASES", cases),
        env_or("STABLESCORE_FUZZ_SEED", seed),
    )
}

/// Prints `{summary} in {seconds} s, {n} failing` and the first `shown` failures.
pub fn report(summary: &str, start: std::time::Instant, failures: &[String], shown: usize) {
    eprintln!(
        "{summary} in {:.2} s, {} failing",
        start.elapsed().as_secs_f64(),
        failures.len()
    );
    for f in failures.iter().take(shown) {
        eprintln!("  {f}");
    }
}

/// The tally of a reader's fuzz run: accepted inputs and failures (a panic, or an error
/// that does not name the file it is about).
pub struct Tally {
    pub n_ok: usize,
    pub failures: Vec<String>,
    start: std::time::Instant,
}

impl Default for Tally {
    fn default() -> Self {
        Self::new()
    }
}

impl Tally {
    pub fn new() -> Self {
        Self {
            n_ok: 0,
            failures: Vec::new(),
            start: std::time::Instant::now(),
        }
    }

    /// Runs one case: `parse` must give `Ok` (counted and returned) or an error whose
    /// message holds `file`, and must not panic. `label` names the case in failures;
    /// `input` gives the text shown for a panic.
    pub fn case<T>(
        &mut self,
        label: &str,
        file: &str,
        input: impl FnOnce() -> String,
        parse: impl FnOnce() -> Result<T, String>,
    ) -> Option<T> {
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse)) {
            Ok(Ok(v)) => {
                self.n_ok += 1;
                Some(v)
            }
            Ok(Err(msg)) => {
                if !msg.contains(file) {
                    self.failures
                        .push(format!("{label}: error without the file: {msg}"));
                }
                None
            }
            Err(_) => {
                self.failures
                    .push(format!("{label}: panic on\n{}", input()));
                None
            }
        }
    }

    /// Prints the summary of `name`'s `cases` and the first failures, and asserts that
    /// there were none.
    pub fn finish(&self, name: &str, cases: usize) {
        report(
            &format!("{name}: {cases} cases, {} accepted,", self.n_ok),
            self.start,
            &self.failures,
            10,
        );
        assert!(
            self.failures.is_empty(),
            "{} failing cases",
            self.failures.len()
        );
    }
}

/// Fuzzes a TOML reader with mutations of `text` (TOML-aware ones on even cases, line
/// and byte ones on odd cases): `parse(input, "fuzz.toml")` must give `Ok` or an error
/// naming `fuzz.toml`, never panic. Returns the tally (already checked for failures).
pub fn fuzz_toml_text<T, E: std::fmt::Display>(
    name: &str,
    text: &str,
    cases: usize,
    seed: u64,
    parse: impl Fn(&str, &str) -> Result<T, E>,
) -> Tally {
    let mut rng = Rng::new(seed);
    let mut tally = Tally::new();
    for i in 0..cases {
        let (data, what) = if i % 2 == 0 {
            mutate_toml(&mut rng, text.as_bytes())
        } else {
            mutate(&mut rng, text.as_bytes(), true)
        };
        let input = String::from_utf8_lossy(&data).into_owned();
        tally.case(
            &format!("case {i} ({what})"),
            "fuzz.toml",
            || input.clone(),
            || parse(&input, "fuzz.toml").map_err(|e| e.to_string()),
        );
    }
    tally.finish(name, cases);
    tally
}

/// [`fuzz_toml_text`] on the shipped `configs/{file}` (which must load as is): at least
/// one mutated `what` must be accepted, else the mutations are too coarse.
pub fn fuzz_shipped_toml<T, E: std::fmt::Display>(
    name: &str,
    file: &str,
    what: &str,
    (cases, seed): (usize, u64),
    parse: impl Fn(&str, &str) -> Result<T, E>,
) {
    let path = format!("{}/../../configs/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("configs/{file}: {e}"));
    if let Err(e) = parse(&text, file) {
        panic!("the shipped {what} loads: {e}");
    }
    let tally = fuzz_toml_text(name, &text, cases, seed, parse);
    assert!(
        tally.n_ok > 0,
        "no mutated {what} was accepted: the mutations are too coarse"
    );
}
