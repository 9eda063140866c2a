"""The ground floor: what every stage shares and that imports no stage.

errors, config (dataclass configs from TOML, with checked ranges), files (atomic writes, safe
reads), frames (coordinate frames and units), parallel (jobs on processes or Ray), log (the
package logger), plots (figures written atomically).
"""
