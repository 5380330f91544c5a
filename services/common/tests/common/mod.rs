//! Test-domain helper shared by the integration tests.

/// A unique iceoryx2 domain for one test. Declare it first in the test so that it is dropped
/// last, after every node of the domain.
///
/// On drop it deletes the domain's global management segment
/// (`/dev/shm/<domain>.<hash>_node.0_10_0.global_mgmt`, 16 bytes): iceoryx2 0.10 keeps that
/// node counter on purpose for the domain's lifetime and never removes it itself, so without
/// this every test run would leave one such file per domain behind.
pub struct TestDomain(pub String);

impl TestDomain {
    pub fn new(test: &str) -> Self {
        Self(format!("svc-{test}-{}", std::process::id()))
    }

    pub fn name(&self) -> &str {
        &self.0
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let prefix = format!("{}.", self.0);
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(&prefix) && name.ends_with(".global_mgmt") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}
