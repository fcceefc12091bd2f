"""Looking at results: the browser viewer and its data, renders and contact sheets."""
