"""psdbake.psd."""
