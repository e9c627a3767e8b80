"""A person as the expert: a local web page for human-in-the-loop trials (``ask4help human serve``),
recorded in SQLite (``db.py``), and the paper's human row from the records (``report.py``)."""
