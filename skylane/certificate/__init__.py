"""The link certificate: `skylane link check FILE --report DIR` (docs/certificate.md).

model (what a certificate says, plain dataclasses), provenance (the document's hash and
signature), build (LinkReports and the capacity study -> the model), sections (plane slices of
the tube and the set A), figures (SVG drawings), wording (the assumptions and number formats
both pages share), render_html, render_markdown, write (the files), options (the flags).
"""
