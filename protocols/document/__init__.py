"""Protocol documents and the link model: schema, loader, link, polytope geometry, link frames
(pure)."""
