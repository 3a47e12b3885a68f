//! Weights and configs from elsewhere: a path that is not a regular file is an error naming
//! it (a device would otherwise be read without end).

use std::path::Path;

#[cfg(unix)]
#[test]
fn weights_and_configs_that_are_devices_are_refused() {
    let dev = burn::tensor::Device::flex();
    let zero = Path::new("/dev/zero");
    let Err(err) = stablescore_infer::model::load_model(zero, &dev) else {
        panic!("a device loaded as a model");
    };
    let err = err.to_string();
    assert!(
        err.contains("not a regular file") && err.contains("/dev/zero"),
        "{err}"
    );
    let Err(err) = stablescore_infer::safetensors::SafeTensors::read(zero) else {
        panic!("a device loaded as a checkpoint");
    };
    assert!(err.to_string().contains("not a regular file"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let Err(err) = stablescore_infer::model::load_model(dir.path(), &dev) else {
        panic!("a folder loaded as a model");
    };
    assert!(err.to_string().contains("not a regular file"), "{err}");
}
