// geometry: filled with nav
