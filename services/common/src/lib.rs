//! arm-service (placeholder)
