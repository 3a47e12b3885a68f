//! Settings shared by the benches of this package.

/// The value of the environment variable `name`, or `default` when it is unset or does
/// not parse.
pub fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The device `BENCH_BACKEND` names: `ndarray`, or else flex.
#[allow(deprecated)]
pub fn device() -> burn::prelude::Device {
    match std::env::var("BENCH_BACKEND").as_deref() {
        #[cfg(feature = "ndarray")]
        Ok("ndarray") => burn::prelude::Device::ndarray(),
        _ => burn::prelude::Device::flex(),
    }
}
