//! End-to-end training on the synthetic stick-figure source: the loss falls, matching
//! improves over the untrained model, checkpoints resume, and the stop flag stops cleanly.

use burn::prelude::*;
use stablescore_train::{TrainConfig, build_source, train};

use crate::common::{log_column, losses, mean, options, resume_options, short_config};

fn tiny_config(steps: usize) -> TrainConfig {
    let mut c = short_config(steps, 128, 10, 6);
    c.model.input_size = 64;
    c.model.embed_dim = 32;
    c.model.encoder_channels = vec![16, 24, 32, 48];
    c.model.decoder_channels = vec![32, 24, 16];
    c
}

#[test]
fn training_reduces_loss_and_improves_matching() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(150);
    let source = build_source(&cfg, None).unwrap();
    let report = train(&options(cfg, dir.path()), source).unwrap();
    assert_eq!(report.steps, 150);
    let l = losses(dir.path());
    assert_eq!(l.len(), 150);
    let (first, last) = (mean(&l[..15]), mean(&l[l.len() - 15..]));
    assert!(last < 0.8 * first, "loss {first:.3} -> {last:.3}");
    let (s0, before) = report.val[0];
    let (s1, after) = *report.val.last().unwrap();
    assert_eq!((s0, s1), (0, 150));
    assert!(
        after.pck10 > before.pck10 + 0.1,
        "PCK@10% untrained {:.3} -> trained {:.3} (raw baseline {:.3})",
        before.pck10,
        after.pck10,
        report.baseline.pck10
    );
    for f in [
        "model.ssc",
        "loss.png",
        "val.csv",
        "config.toml",
        "report.json",
        "checkpoint/state.json",
    ] {
        assert!(dir.path().join(f).exists(), "{f} written");
    }
    // The shipped half-precision file loads as a model.
    let m = stablescore_infer::model::load_model(&dir.path().join("model.ssc"), &Device::flex())
        .unwrap();
    assert_eq!(m.config.input_size, 64);
}

#[test]
fn resume_continues_from_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(6);
    let source = build_source(&cfg, None).unwrap();
    train(&options(cfg.clone(), dir.path()), source.clone()).unwrap();
    let mut more = cfg.clone();
    more.train.steps = 10;
    let opts = resume_options(more, dir.path());
    let report = train(&opts, source.clone()).unwrap();
    assert_eq!(report.start_step, 6);
    assert_eq!(report.steps, 10);
    let l = losses(dir.path());
    assert_eq!(l.len(), 10, "log continues");
    let steps: Vec<usize> = log_column(dir.path(), 0);
    assert_eq!(steps, (1..=10).collect::<Vec<_>>());
    // A different architecture is refused with the checkpoint named.
    let mut other = cfg;
    other.model.embed_dim = 16;
    let opts = resume_options(other, dir.path());
    let err = format!("{:#}", train(&opts, source).unwrap_err());
    assert!(
        err.contains("state.json") && err.contains("architecture"),
        "{err}"
    );
}

#[test]
fn stop_flag_saves_a_checkpoint_and_stops() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(50);
    let source = build_source(&cfg, None).unwrap();
    let opts = options(cfg, dir.path());
    opts.stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let report = train(&opts, source).unwrap();
    assert!(report.interrupted);
    assert_eq!(report.steps, 1);
    let state = std::fs::read_to_string(dir.path().join("checkpoint/state.json")).unwrap();
    assert!(state.contains("\"step\": 1"), "{state}");
}

#[test]
fn init_fine_tunes_from_a_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let cfg = tiny_config(60);
    let source = build_source(&cfg, None).unwrap();
    let trained = train(&options(cfg.clone(), &first), source.clone()).unwrap();
    let (_, untrained) = trained.val[0];
    let (_, end) = *trained.val.last().unwrap();

    // Step 0 of the fine-tune validates the file's weights (f16-rounded), not a fresh net.
    let second = dir.path().join("second");
    let mut opts = options(tiny_config(1), &second);
    opts.init = Some(first.join("model.ssc"));
    let tuned = train(&opts, source.clone()).unwrap();
    let (s0, start) = tuned.val[0];
    assert_eq!(s0, 0);
    assert!(
        (start.pck10 - end.pck10).abs() < 0.05 && start.pck10 > untrained.pck10 + 0.05,
        "fine-tune starts at PCK@10 {:.3}; the file ended at {:.3}, untrained {:.3}",
        start.pck10,
        end.pck10,
        untrained.pck10
    );

    // Another architecture than the file's is refused, naming the file.
    let mut other = tiny_config(1);
    other.model.embed_dim = 16;
    let mut opts = options(other, &dir.path().join("third"));
    opts.init = Some(first.join("model.ssc"));
    let err = train(&opts, source).unwrap_err().to_string();
    assert!(
        err.contains("model.ssc") && err.contains("architecture"),
        "{err}"
    );
}
