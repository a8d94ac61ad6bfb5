# A GitHub Actions workflow running an excavlog campaign in 3 shards (a matrix), then
# merging them: .github/workflows/campaign.yml
name: campaign
on: workflow_dispatch
jobs:
  campaign:
    runs-on: ubuntu-latest
    strategy:
      matrix:
        shard: [1, 2, 3]
    steps:
      - uses: actions/checkout@v4
      - run: cargo build --release
      - run: >-
          ./target/release/excavlog replay campaign logs/
          --controller-file variants.toml
          --shard ${{ matrix.shard }}/3 --quiet
          --out out/shard-${{ matrix.shard }}
      - uses: actions/upload-artifact@v4
        with:
          name: shard-${{ matrix.shard }}
          path: out/shard-${{ matrix.shard }}
  merge:
    needs: campaign
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - run: cargo build --release
      - uses: actions/download-artifact@v4
        with:
          path: out
      - run: ./target/release/excavlog merge out/shard-* --out out/all
