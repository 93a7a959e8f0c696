"""Protocol documents and the link model: schema, strict JSON decoding, loader, link, polytope
geometry, link frames (pure)."""
