"""swarmcap web package."""
