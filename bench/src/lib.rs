//! arm-bench (placeholder)
