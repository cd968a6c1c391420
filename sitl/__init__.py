"""swarmcap sitl package."""
