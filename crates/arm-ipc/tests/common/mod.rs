//! Test-domain helper shared by the integration tests.

/// A unique iceoryx2 domain for one test. Declare it first in the test so that it is dropped
/// last, after every node of the domain.
///
/// On drop it deletes what a domain keeps for its lifetime (`remove_domain_leftovers`):
/// iceoryx2's node counter and the services' doorbells, so that test runs leave nothing
/// behind.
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
        arm_ipc::remove_domain_leftovers(&self.0);
    }
}
