//! arm-report (placeholder)
