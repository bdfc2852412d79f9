"""Read-only SQL over a result database (`dustcollide query`): what is accepted, checked before the
database is opened, and its execution on a read-only connection (db.read_only_engine)."""
from __future__ import annotations

import re

from dustcollide.campaign.errors import UserError

_QUERY_EXPECTED = "expected one read-only statement (SELECT, WITH ... SELECT, VALUES, EXPLAIN or a read-only PRAGMA)"
_SQL_TOKENS = re.compile(r"""'(?:[^']|'')*'|"(?:[^"]|"")*"|`[^`]*`|\[[^\]]*\]|--[^\n]*|/\*.*?(?:\*/|$)|;""", re.S)
_PRAGMA = re.compile(r"^pragma\s+(?:(?:main|temp)\s*\.\s*)?(\w+)\s*(?:(=)\s*(.*)|\(\s*(.*?)\s*\))?\s*$", re.I | re.S)
_BIND = re.compile(r"(?<![:\w\\]):(?=\w)")  # where sqlalchemy.text() sees a bind parameter


def check_read_only_sql(sql: str) -> str:
    """Refuse what is not one read-only statement, before the database is opened; returns it."""
    parts, last = [], 0
    for m in _SQL_TOKENS.finditer(sql):  # literals and comments cannot hide a ';' or a keyword
        tok = m.group(0)
        if tok == ";":
            parts.append(sql[last:m.start()])
            last = m.end()
    parts.append(sql[last:])
    statements = [p for p in parts if _SQL_TOKENS.sub(" ", p).strip()]
    if len(statements) != 1:
        raise UserError(f"query: {len(statements)} statements given; {_QUERY_EXPECTED}")
    bare = _SQL_TOKENS.sub(lambda m: " " if m.group(0).startswith(("--", "/*")) else m.group(0),
                           statements[0]).strip()
    word = (re.match(r"\w+", bare) or [""])[0].lower()
    if word == "pragma":
        from dustcollide.campaign.db import pragma_is_read_only
        m = _PRAGMA.match(bare)
        if not m or m.group(2) or not pragma_is_read_only(m.group(1), m.group(4) or None):
            raise UserError(f"query: {bare.splitlines()[0][:60]!r} is refused: only PRAGMAs that read "
                            f"(e.g. PRAGMA table_info(runs), PRAGMA user_version), never one that sets a value")
    elif word not in ("select", "with", "values", "explain"):
        raise UserError(f"query: {word.upper() or 'an empty statement'} is refused; {_QUERY_EXPECTED}")
    return statements[0]


def run_query(sql: str, db: str) -> tuple[list, list]:
    """(column names, rows as tuples) of one read-only statement; UserError for anything else."""
    from sqlalchemy import text
    from sqlalchemy.exc import DBAPIError
    from dustcollide.campaign.db import read_only_engine
    statement = check_read_only_sql(sql)
    engine = read_only_engine(db)
    try:
        with engine.connect() as conn:
            raw = conn.connection.dbapi_connection
            try:
                # text() would read ":word" (also in a comment) as a bind parameter: escape it
                result = conn.execute(text(_BIND.sub(r"\\:", statement)))
                if not result.returns_rows:
                    raise UserError(f"query: the statement returns no rows; {_QUERY_EXPECTED}")
                columns, rows = list(result.keys()), [tuple(r) for r in result.fetchall()]
            except DBAPIError as exc:
                refused = getattr(raw, "refused", None)
                if refused:
                    raise UserError(f"query: refused: the statement would {refused[0]} "
                                    f"(the database is opened read-only); {_QUERY_EXPECTED}") from None
                raise UserError(f"query: {str(exc.orig).splitlines()[0]}") from None
    finally:
        engine.dispose()
    return columns, rows
