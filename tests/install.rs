//! Installing and finding: `scripts/install.sh` into a temporary prefix, the installed binary run
//! from another directory with its default models; what `--version` reports; the shell
//! completions.

mod util;

use std::path::{Path, PathBuf};
use std::process::Command;

use util::{root, temp_dir, Cli, DETECTOR_TINY, IMPORTANCE_TINY};

/// A bundled demo clip, by absolute path (the installed binary runs elsewhere).
fn demo_clip() -> PathBuf {
    root().join(util::fixture(
        "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    ))
}

/// The variables that would otherwise decide the look-up, removed.
fn without_lookup_env(cli: Cli) -> Cli {
    cli.env_remove("ORT_DYLIB_PATH")
        .env_remove("OPENVINO_LIB_DIR")
        .env_remove("IMPORTANCE_CLI_MODELS")
}

/// `scripts/install.sh --prefix PREFIX --binary <the binary cargo built>`.
fn install(prefix: &Path) {
    let out = Command::new("bash")
        .arg(root().join("scripts/install.sh"))
        .arg("--prefix")
        .arg(prefix)
        .arg("--binary")
        .arg(env!("CARGO_BIN_EXE_importance-cli"))
        .current_dir(root())
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .expect("cannot run scripts/install.sh");
    assert!(
        out.status.success(),
        "scripts/install.sh failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn version_lines(cli: Cli) -> Vec<String> {
    let out = cli.arg("--version").run();
    assert_eq!(out.code, Some(0), "{out:?}");
    out.stdout.lines().map(str::to_string).collect()
}

#[test]
fn the_installed_binary_runs_from_anywhere_with_its_default_models() {
    let prefix_dir = temp_dir();
    let prefix = prefix_dir.path();
    install(prefix);
    let models = prefix.join("share/importance-cli/models");
    for rel in [
        "bin/importance-cli",
        "lib/libonnxruntime.so",
        "share/importance-cli/models/road/importance.onnx",
        "share/importance-cli/models/road/detector.onnx",
        "share/importance-cli/models/road/LICENSE-YOLOX",
        "share/importance-cli/models/synth/importance.onnx",
        "share/importance-cli/models/synth/detector.onnx",
    ] {
        assert!(prefix.join(rel).is_file(), "{rel} not installed");
    }

    let elsewhere = temp_dir();
    let installed = || {
        without_lookup_env(Cli::new())
            .program(prefix.join("bin/importance-cli"))
            .current_dir(elsewhere.path())
    };
    let got = installed()
        .arg("score")
        .arg(demo_clip())
        .args(["--models", "synth"])
        .run()
        .success();
    let path = |v: &serde_json::Value| v["path"].as_str().map(PathBuf::from);
    assert_eq!(
        path(&got["models"]["importance"]),
        Some(models.join("synth/importance.onnx"))
    );
    assert_eq!(
        path(&got["models"]["detector"]),
        Some(models.join("synth/detector.onnx"))
    );

    // The same result as the checkout's binary with the checkout's models named on the command
    // line: the installed files are those models, and its ONNX Runtime computes the same.
    let expected = Cli::new()
        .arg("score")
        .arg(demo_clip())
        .args(["--importance-model", "models/synth/importance.onnx"])
        .args(["--detector-model", "models/synth/detector.onnx"])
        .run()
        .success();
    assert!(
        !expected["objects"].as_array().unwrap().is_empty(),
        "{expected}"
    );
    for key in ["objects", "threshold", "frame", "window"] {
        assert_eq!(got[key], expected[key], "{key}");
    }
    for model in ["importance", "detector"] {
        assert_eq!(
            got["models"][model]["sha256"],
            expected["models"][model]["sha256"]
        );
    }

    // What it found, and from where: the prefix, not the checkout it was built in.
    let lines = version_lines(installed());
    let lib = prefix.join("lib/libonnxruntime.so");
    assert!(
        lines[1].starts_with("ONNX Runtime: 1.")
            && lines[1].ends_with(&format!(
                ", {} (in the executable's install prefix)",
                lib.display()
            )),
        "{lines:?}"
    );
    assert_eq!(
        lines[3],
        format!(
            "default models: {} (in the executable's install prefix)",
            models.display()
        )
    );
}

/// An OpenVINO build takes its libraries along, and runs on them from the prefix.
#[cfg(feature = "openvino")]
#[test]
fn an_openvino_build_installs_its_libraries() {
    let prefix_dir = temp_dir();
    let prefix = prefix_dir.path();
    install(prefix);
    assert!(prefix.join("lib/libopenvino_c.so").exists());
    let elsewhere = temp_dir();
    let installed = || {
        without_lookup_env(Cli::new())
            .program(prefix.join("bin/importance-cli"))
            .current_dir(elsewhere.path())
    };
    let lines = version_lines(installed());
    assert!(
        lines[2].starts_with(&format!(
            "OpenVINO: built in; libraries {}",
            prefix.join("lib").display()
        )),
        "{lines:?}"
    );
    let got = installed()
        .arg("score")
        .arg(demo_clip())
        .args(["--models", "synth", "--backend", "openvino"])
        .run()
        .success();
    assert_eq!(got["models"]["importance"]["backend"], "openvino");
}

#[test]
fn version_names_the_runtime_the_backends_and_the_default_models() {
    let lines = version_lines(without_lookup_env(Cli::new()));
    assert_eq!(lines.len(), 5, "{lines:?}");
    assert_eq!(
        lines[0],
        format!("importance-cli {}", env!("CARGO_PKG_VERSION"))
    );
    let checkout_lib = root().join(".ort/lib/libonnxruntime.so");
    // The version the library itself reports: the wheel's file name carries it too.
    let file = std::fs::read_link(&checkout_lib).unwrap();
    let version = file
        .to_string_lossy()
        .trim_start_matches("libonnxruntime.so.")
        .to_string();
    assert_eq!(
        lines[1],
        format!(
            "ONNX Runtime: {version}, {} (in the checkout it was built in)",
            checkout_lib.display()
        )
    );
    if cfg!(feature = "openvino") {
        assert!(lines[2].starts_with("OpenVINO: built in; "), "{lines:?}");
    } else {
        assert_eq!(
            lines[2],
            "OpenVINO: not built in (a build with `--features openvino` has it)"
        );
    }
    assert_eq!(
        lines[3],
        format!(
            "default models: {} (in the checkout it was built in)",
            root().join("models").display()
        )
    );
    // Which set is the default, and why.
    assert!(
        lines[4].starts_with("default model set: road (YOLOX-Nano (COCO) detector and ")
            && lines[4].contains("for real dashcam video")
            && lines[4].contains("; --models synth: the demo models"),
        "{lines:?}"
    );

    // The variables come first, and what they name is reported as it is.
    let empty = temp_dir();
    let lines = version_lines(
        Cli::new()
            .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
            .env("IMPORTANCE_CLI_MODELS", empty.path()),
    );
    assert!(
        lines[1].starts_with("ONNX Runtime: not found: /nonexistent/libonnxruntime.so: "),
        "{lines:?}"
    );
    assert!(lines[1].contains("(from $ORT_DYLIB_PATH)"), "{lines:?}");
    assert_eq!(
        lines[3],
        format!(
            "default models: {} (from $IMPORTANCE_CLI_MODELS), without road/ and synth/",
            empty.path().display()
        )
    );

    // -V stays short.
    let out = Cli::new().arg("-V").run();
    assert_eq!(
        out.stdout,
        format!("importance-cli {}\n", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn the_models_variable_chooses_the_default_models() {
    let dir = temp_dir();
    std::fs::copy(
        root().join(IMPORTANCE_TINY),
        dir.path().join("importance.onnx"),
    )
    .unwrap();
    std::fs::copy(root().join(DETECTOR_TINY), dir.path().join("detector.onnx")).unwrap();
    let got = Cli::new()
        .args(["score", util::fixture("fixtures/clips/textured.mp4")])
        .env("IMPORTANCE_CLI_MODELS", dir.path())
        .run()
        .success();
    assert_eq!(
        got["models"]["importance"]["path"],
        dir.path()
            .join("importance.onnx")
            .to_string_lossy()
            .as_ref()
    );
    // A variable naming a folder without the models: the model is not found (exit 4), and the
    // message names the file and the flag.
    let empty = temp_dir();
    let missing = empty.path().join("road/importance.onnx");
    Cli::new()
        .args(["score", util::fixture("fixtures/clips/textured.mp4")])
        .env("IMPORTANCE_CLI_MODELS", empty.path())
        .run()
        .failure(4, &[&missing.to_string_lossy(), "--importance-model"]);
}

#[test]
fn completions_for_bash_zsh_and_fish() {
    for (shell, marker) in [
        ("bash", "complete -F _importance__cli"),
        ("zsh", "#compdef importance-cli"),
        ("fish", "complete -c importance-cli"),
    ] {
        let out = Cli::new().args(["completions", shell]).run();
        assert_eq!(out.code, Some(0), "{out:?}");
        assert!(out.stdout.contains(marker), "{shell}: no {marker:?}");
        for word in ["score", "batch", "stream", "eval", "importance-model"] {
            assert!(out.stdout.contains(word), "{shell}: no {word}");
        }
        // The hidden benchmark helper is not offered.
        assert!(!out.stdout.contains("bench-sessions"), "{shell}");
    }
    Cli::new().args(["completions", "tcsh"]).run().usage_error();
}

/// The binary links only the FFmpeg libraries it uses. libavdevice (capture devices, which a CLI
/// that reads files never opens) would pull in about 200 more shared libraries whose symbols the
/// loader binds at every start: 0.1 s per run, more than `batch` spends on a short clip.
#[test]
fn the_binary_does_not_link_ffmpeg_device_or_filter_libraries() {
    let out = Command::new("readelf")
        .arg("--dynamic")
        .arg(env!("CARGO_BIN_EXE_importance-cli"))
        .output()
        .expect("cannot run readelf (binutils)");
    assert!(out.status.success(), "readelf failed");
    let dynamic = String::from_utf8_lossy(&out.stdout);
    let needed: Vec<&str> = dynamic.lines().filter(|l| l.contains("(NEEDED)")).collect();
    assert!(
        needed.iter().any(|l| l.contains("libavcodec")),
        "no libavcodec among {needed:?}"
    );
    for unwanted in ["libavdevice", "libavfilter"] {
        assert!(
            !needed.iter().any(|l| l.contains(unwanted)),
            "{unwanted} is linked: {needed:?}"
        );
    }
}
