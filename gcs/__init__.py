"""swarmcap gcs package."""
