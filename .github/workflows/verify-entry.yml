# Maintainers' check of new leaderboard entries: re-run each unverified entry's agent on public
# streams and on the hidden scenes (con-bench verify), with the hidden-split key held as the
# repository secret CON_BENCH_HIDDEN_KEY. It cannot run without that secret; tests/test_integrity.py
# runs the same commands with a test key.
name: verify leaderboard entries

on:
  pull_request:
    paths: ["leaderboard/**"]

jobs:
  verify:
    runs-on: ubuntu-latest
    timeout-minutes: 120
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: install (CPU torch first, as the README says)
        run: |
          pip install torch --index-url https://download.pytorch.org/whl/cpu
          pip install -e ".[models]"
      - name: the leaderboard checks out (schema, re-scoring, records)
        run: con-bench leaderboard --check
      - name: verify every entry not yet verified with the board's ranking key
        env:
          CON_BENCH_HIDDEN_KEY: ${{ secrets.CON_BENCH_HIDDEN_KEY }}
        run: |
          test -n "$CON_BENCH_HIDDEN_KEY" || { echo "the CON_BENCH_HIDDEN_KEY secret is not set"; exit 1; }
          # Each unverified entry's agent file is found in the pull request by its SHA-256.
          python - <<'PY' > to_verify.txt
          import hashlib, json, pathlib
          board = json.loads(pathlib.Path("leaderboard/leaderboard.json").read_text())
          entries, ranking = board["entries"], board.get("ranking_key_id")
          files = {hashlib.sha256(p.read_bytes()).hexdigest(): p for p in pathlib.Path(".").rglob("*.py")
                   if ".git" not in p.parts}
          for e in entries:
              # unverified, or verified with a retired key (awaiting re-verification after a rotation)
              if e["verification"] is None or e["verification"]["key_id"] != ranking:
                  agent = files.get(e["agent_sha256"])
                  if agent is None:
                      raise SystemExit(f"entry {e['name']!r}: no agent file with SHA-256 {e['agent_sha256']}")
                  print(f"leaderboard/{e['results_file']} {agent}")
          PY
          status=0
          while read -r results agent; do
            con-bench verify "$results" --agent "$agent" --workers 2 --leaderboard leaderboard || status=1
          done < to_verify.txt
          con-bench leaderboard --check
          exit $status
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: verification-records
          path: |
            runs/verify/
            leaderboard/leaderboard.json
