//! The execution provider is the caller's choice, never a silent fallback:
//! asking for CUDA from a CPU-only ONNX Runtime is a typed error naming the
//! library and what to install.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Bundle, Error, Monitor, MonitorConfig, Provider, RuntimeError, SessionOptions};

#[test]
fn cuda_without_the_gpu_library_is_a_clear_error() {
    let rt = common::runtime();
    if rt.has_provider(Provider::Cuda) {
        eprintln!("skipped: this ONNX Runtime has the CUDA provider");
        return;
    }
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let cfg = MonitorConfig {
        session: SessionOptions {
            provider: Provider::Cuda,
            ..Default::default()
        },
        ..Default::default()
    };
    let e = Monitor::from_bundle(&rt, &b, cfg).unwrap_err();
    assert!(
        matches!(
            &e,
            Error::Runtime(RuntimeError::Provider {
                provider: "cuda",
                ..
            })
        ),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("onnxruntime-gpu") && msg.contains("--provider cpu"),
        "{msg}"
    );
    // the CPU provider is the default and always there
    assert!(rt.has_provider(Provider::Cpu));
    assert!(Monitor::from_bundle(&rt, &b, MonitorConfig::default()).is_ok());
}

#[test]
fn provider_names_parse() {
    assert_eq!("cpu".parse::<Provider>().unwrap(), Provider::Cpu);
    assert_eq!("CUDA".parse::<Provider>().unwrap(), Provider::Cuda);
    assert!("tpu".parse::<Provider>().is_err());
    assert_eq!(Provider::Cuda.as_str(), "cuda");
}
