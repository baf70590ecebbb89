"""One module per volume file format; each opens a file into a lazy ``common.Source`` (see ``core.io``)."""
