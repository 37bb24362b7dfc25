//! Helpers shared by the integration tests.

use std::process::Command;

/// Whether python3 with numpy and Pillow can run the tools' scripts. CI
/// installs them and sets VIEWMAP_REQUIRE_PYTHON=1, so there a missing
/// one fails the test; elsewhere the caller skips (this says so).
pub fn python_with_numpy_and_pillow() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import numpy, PIL"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("VIEWMAP_REQUIRE_PYTHON").is_err(),
            "python3 with numpy and Pillow is required but missing"
        );
        eprintln!("skipping: python3 with numpy and Pillow not available");
    }
    ok
}
