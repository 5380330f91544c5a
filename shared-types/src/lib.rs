//! arm-types (placeholder)
