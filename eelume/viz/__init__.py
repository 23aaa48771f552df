"""Visualisation: meshcat viewer, replays, offline HTML pages and the headless-browser check."""
