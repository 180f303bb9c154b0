# Deployments of the build for a Prefect work pool (beside `python -m flows.deploy serve`).
#
# From the project root, against a running server (PREFECT_API_URL set):
#   prefect work-pool create uavcover --type process      # once per server
#   prefect --no-prompt deploy --all                      # registers the two deployments below
#   prefect worker start --pool uavcover                  # runs them; Ctrl-C (SIGINT) stops it
#   prefect deployment run 'build-scenario/default-pool' --watch
#
# Without a `pull` section, `prefect deploy` records this folder as the flow's working
# directory, so the scenario paths below resolve against the project root.  The stage
# cache is the flow's own (`<output_root>/.stage-cache`, or the `cache_dir` parameter):
# the worker, `uavcover build` and the served deployments share it.  Names end in
# `-pool` so that a `serve` runner (which polls for `build-scenario/default` by id) never
# picks up a run meant for a worker.
name: uavcover
prefect-version: 3.9.4

build: null
push: null

deployments:
  - name: default-pool
    description: Build scenarios/default.toml (the synthetic city) and publish the dataset
    entrypoint: flows/prefect_flows.py:build_scenario
    tags: [uavcover]
    parameters:
      scenario: scenarios/default.toml
      quiet: true
    work_pool:
      name: uavcover
      job_variables: {}
  - name: san-francisco-pool
    description: Build scenarios/san-francisco.toml (../shared/data/sf) and publish the dataset
    entrypoint: flows/prefect_flows.py:build_scenario
    tags: [uavcover]
    parameters:
      scenario: scenarios/san-francisco.toml
      quiet: true
    work_pool:
      name: uavcover
      job_variables: {}
