openapi: 3.1.0
info:
  title: collic calibration service
  version: 0.1.0
  summary: Calibrate neck-muscle controllers of a head-neck model against volunteer traces.
  description: |
    `collic serve` runs this API. Labs POST a motion trace (CSV, or C3D with the
    head and platform markers named) and a calibration config; the job is queued
    durably in SQLite and fitted by worker threads. Poll `GET /calibrations/{id}`
    or follow `GET /calibrations/{id}/events` (server-sent events), then read the
    fitted parameter set. Every error is an RFC 9457 problem document
    (`application/problem+json`) naming the field and the reason.

    When the server has a token (`COLLIC_TOKEN`), every POST needs
    `Authorization: Bearer <token>`. Timestamps are RFC 3339 UTC; SI units
    throughout, carried in field and column names (`_s`, `_m`, `_rad`, ...).
  license:
    name: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - bearer: []
tags:
  - name: calibrations
  - name: data
  - name: clusters
  - name: catalog
  - name: operations
  - name: campaigns
paths:
  /calibrations:
    post:
      tags: [calibrations]
      operationId: createCalibration
      summary: Queue a calibration
      description: |
        JSON body: the config with the trace inline as CSV text in
        `trace.content`; or `multipart/form-data` with a `config` part (JSON)
        and a `trace` file part (CSV or C3D). With an `Idempotency-Key`, the
        same request returns the job created first; another request with the
        same key is a 409.
      security:
        - bearer: []
      parameters:
        - name: Idempotency-Key
          in: header
          required: false
          schema: {type: string, minLength: 1, maxLength: 200}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/CalibrationRequest'}
          multipart/form-data:
            schema: {$ref: '#/components/schemas/CalibrationUpload'}
      responses:
        '202':
          description: Queued (or, with a replayed Idempotency-Key, the existing job).
          headers:
            Location:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Accepted'}
        '400': {$ref: '#/components/responses/Problem'}
        '401': {$ref: '#/components/responses/Problem'}
        '409': {$ref: '#/components/responses/Problem'}
        '413': {$ref: '#/components/responses/Problem'}
        '415': {$ref: '#/components/responses/Problem'}
        '422': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
    get:
      tags: [calibrations]
      operationId: listCalibrations
      summary: List calibrations, newest first
      parameters:
        - {name: subject, in: query, schema: {type: string}}
        - {name: status, in: query, schema: {$ref: '#/components/schemas/JobStatus'}}
        - {name: controller, in: query, schema: {type: string}}
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobPage'}
        '400': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /calibrations/{id}:
    get:
      tags: [calibrations]
      operationId: getCalibration
      summary: A calibration job with its progress, result or error
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The job.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /calibrations/{id}/events:
    get:
      tags: [calibrations]
      operationId: calibrationEvents
      summary: Server-sent events of a job
      description: |
        `event: progress` with `{id, status, attempts, progress}` whenever the
        job changes, then one `event: done` with the final job (as
        `GET /calibrations/{id}`), after which the stream ends.
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: An event stream.
          content:
            text/event-stream:
              schema: {type: string}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /calibrations/{id}/history:
    get:
      tags: [calibrations]
      operationId: calibrationHistory
      summary: Swarm history (one entry per optimiser iteration and attempt)
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The history.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/History'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /calibrations/{id}/cancel:
    post:
      tags: [calibrations]
      operationId: cancelCalibration
      summary: Cancel a job
      description: A queued job is cancelled at once; a running job stops at its next check. A finished job is a 409.
      security:
        - bearer: []
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '202':
          description: Cancelled or cancel requested.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Problem'}
        '404': {$ref: '#/components/responses/Problem'}
        '409': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /subjects:
    get:
      tags: [data]
      operationId: listSubjects
      summary: Subjects
      parameters:
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/SubjectPage'}
        '400': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /subjects/{id}:
    get:
      tags: [data]
      operationId: getSubject
      summary: A subject with its traces and parameter sets
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The subject.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/SubjectDetail'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /parameter-sets:
    get:
      tags: [data]
      operationId: listParameterSets
      summary: Parameter sets, newest first
      parameters:
        - {name: controller, in: query, schema: {type: string}}
        - {name: subject, in: query, schema: {type: string}}
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ParameterSetPage'}
        '400': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
    post:
      tags: [data]
      operationId: importParameterSet
      summary: Import a parameter set fitted elsewhere (with provenance)
      security:
        - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/ParameterSetImport'}
      responses:
        '201':
          description: Stored.
          headers:
            Location:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ParameterSet'}
        '400': {$ref: '#/components/responses/Problem'}
        '401': {$ref: '#/components/responses/Problem'}
        '413': {$ref: '#/components/responses/Problem'}
        '415': {$ref: '#/components/responses/Problem'}
        '422': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /parameter-sets/{id}:
    get:
      tags: [data]
      operationId: getParameterSet
      summary: A parameter set
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The set.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ParameterSet'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /clusters:
    post:
      tags: [clusters]
      operationId: createClusterRun
      summary: Cluster the stored parameter sets of a controller and store the run
      description: |
        Normalises every parameter (by the controller's bounds or z-score), clusters
        with seeded k-means++ (or a diagonal Gaussian mixture), choosing k by mean
        silhouette over k_min..k_max unless k is given. Input sets are sorted by id
        first, so the result does not depend on their order; the same sets, settings
        and seed give the same result. Sets lacking one of the controller's
        parameters are skipped (listed in config.skipped_sets).
      security:
        - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/ClusterRequest'}
      responses:
        '201':
          description: Clustered and stored.
          headers:
            Location:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ClusterRun'}
        '400': {$ref: '#/components/responses/Problem'}
        '401': {$ref: '#/components/responses/Problem'}
        '413': {$ref: '#/components/responses/Problem'}
        '415': {$ref: '#/components/responses/Problem'}
        '422': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
    get:
      tags: [clusters]
      operationId: listClusterRuns
      summary: Stored cluster runs, newest first (results without points)
      parameters:
        - {name: controller, in: query, schema: {type: string}}
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ClusterRunPage'}
        '400': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /clusters/export:
    get:
      tags: [clusters]
      operationId: exportFleet
      summary: Sample a fleet of occupant parameter sets from a clustering (JSON, CSV, LS-DYNA or collic archive)
      description: |
        Clusters like POST /clusters (settings as query parameters, nothing stored),
        or reads a stored run (cluster_run). Each occupant's cluster is drawn in
        proportion to cluster size; within it the parameters are drawn from the
        cluster's triangular fuzzy numbers (marginals) joined by a Gaussian copula
        fitted to the members' ranks (sampling=copula, keeps the within-cluster
        correlations) or independently (sampling=independent), clamped into the
        controller bounds. support=minmax uses the members' extremes, a robust
        support such as p05-p95 their percentiles (peak at the median).
        `seed` seeds the clustering and, unless fleet_seed is given, the sampling.
        The same query returns the same bytes. Every export names the cluster run
        (id, or null with its settings and input sets for a fresh clustering), the
        member parameter-set ids of each cluster, the sampling method, support and
        seed (JSON: provenance, sampling; CSV: `#` comment lines, then the header
        `occupant,cluster,<name>[<unit>],...`).
        format=lsdyna: a zip with one LS-DYNA keyword include per occupant
        (occupants/occupant_NNNNN.k: *KEYWORD, a `$` provenance header, *PARAMETER
        cards `R<NAME>` in 10-character fields, *END), index.csv and fleet.json;
        names are at most 8 characters (rule in crates/collic-cluster/src/formats.rs;
        lsdyna_prefix, lsdyna_names override). format=collic: a zip of
        collic-occupant/1 files (collic simulate --occupant, collic fleet simulate),
        index.csv and fleet.json. Archives take at most 10000 occupants. MADYMO is
        not offered (no documented convention for defined parameters was found).
      parameters:
        - {name: controller, in: query, schema: {type: string}, description: Required unless cluster_run is given; with cluster_run it must be the run's controller.}
        - {name: k, in: query, schema: {type: string, default: auto}, description: '"auto" or an integer'}
        - {name: k_min, in: query, schema: {type: integer, default: 2}}
        - {name: k_max, in: query, schema: {type: integer, default: 8}}
        - {name: method, in: query, schema: {type: string, enum: [kmeans, gmm], default: kmeans}}
        - {name: normalise, in: query, schema: {type: string, enum: [bounds, zscore], default: bounds}}
        - {name: seed, in: query, schema: {type: integer, minimum: 0, default: 1}}
        - {name: fleet_seed, in: query, schema: {type: integer, minimum: 0}, description: Seed of the sampling (default seed).}
        - {name: format, in: query, schema: {type: string, enum: [json, csv, lsdyna, collic], default: json}}
        - {name: fleet_size, in: query, schema: {type: integer, minimum: 1, maximum: 100000, default: 100}, description: At most 10000 for lsdyna and collic.}
        - {name: sampling, in: query, schema: {type: string, enum: [copula, independent], default: copula}}
        - {name: support, in: query, schema: {type: string, default: minmax, pattern: '^(minmax|p[0-9]{1,3}-p[0-9]{1,3})$'}, description: minmax or a symmetric percentile range (p05-p95, p10-p90).}
        - {name: lsdyna_prefix, in: query, schema: {type: string}, description: 'format=lsdyna: prefix of every parameter name (counts against the 8 characters).'}
        - {name: lsdyna_names, in: query, schema: {type: string}, description: 'format=lsdyna: explicit names, param:NAME,... (at most 8 characters A-Z, 0-9, _).'}
        - {name: cluster_run, in: query, schema: {type: string}, description: Export a stored run instead of clustering again.}
        - {name: scenario, in: query, schema: {type: string}}
        - {name: model, in: query, schema: {type: string}}
        - {name: tag, in: query, schema: {type: string}}
        - {name: max_cost, in: query, schema: {type: number}}
        - {name: since, in: query, schema: {type: string, format: date-time}}
        - {name: until, in: query, schema: {type: string, format: date-time}}
      responses:
        '200':
          description: 'The fleet; Content-Disposition: attachment; filename="fleet-<controller>.json|csv|lsdyna.zip|collic.zip".'
          headers:
            Content-Disposition:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/FleetExport'}
            text/csv:
              schema: {type: string}
            application/zip:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/Problem'}
        '404': {$ref: '#/components/responses/Problem'}
        '422': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /clusters/{id}:
    get:
      tags: [clusters]
      operationId: getClusterRun
      summary: A stored cluster run with its points
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The run.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ClusterRun'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /campaigns:
    post:
      tags: [campaigns]
      operationId: createCampaign
      summary: Queue one calibration per trace and controller
      description: |
        `multipart/form-data` with a `manifest` part (JSON, a CampaignManifest;
        or a `manifest.json` at the root of the archive) and the trace files:
        `files` parts (repeatable, the part's filename is the file's name)
        and/or one `archive` part (`.zip`, `.tar.gz`, `.tgz` or `.tar`) of CSV,
        C3D and NBDL-format run files (NBDL runs are CSV files with the NBDL
        columns in any of their units, read by the run-file parser: a
        byte-order mark and quoted fields are allowed; their jobs fit the scenario `nbdl-frontal` built from the file
        itself, whatever scenario the template names, and drop the template's
        `window` and `channels`; a template `nbdl-frontal:options` keeps its
        options). Archives are unpacked in memory: nothing is written outside
        the store. Every file is read at once: a file that is not a readable
        trace (bad CSV, not a C3D) gets jobs that are failed from the start,
        with a reason naming the file, and is listed in `failed_at_submit`;
        the other jobs are queued. Request problems are a 4xx problem naming
        the problem and store nothing: no manifest, no files, an empty
        archive, a manifest naming a file that is not uploaded (or a file no
        entry names), more than 1000 files or manifest entries, path
        traversal (`..`, absolute paths, drive letters, backslashes), nested
        archives, links, an unknown controller, a config every file rejects
        (413 when the archive unpacks to more than four request bodies).
      security:
        - bearer: []
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema: {$ref: '#/components/schemas/CampaignUpload'}
      responses:
        '202':
          description: Stored; its jobs are queued.
          headers:
            Location:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/CampaignAccepted'}
        default: {$ref: '#/components/responses/Problem'}
    get:
      tags: [campaigns]
      operationId: listCampaigns
      summary: Campaigns, newest first
      parameters:
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: A page of campaigns.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/CampaignPage'}
        default: {$ref: '#/components/responses/Problem'}
  /campaigns/{id}:
    get:
      tags: [campaigns]
      operationId: getCampaign
      summary: A campaign's status, jobs, failures and cluster runs
      description: |
        Counts by status, overall progress (mean of the jobs' fractions, an
        ended job counting 1), every job with its file and latest progress,
        the failures with reasons naming the file, and, once every job has
        ended and the manifest asked for it, one cluster run per controller
        over the campaign's parameter sets (`cluster.state` `pending` ->
        `running` -> `done`; `none` when no cluster run was asked for).
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The campaign.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Campaign'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /fleet-simulations:
    get:
      tags: [clusters]
      operationId: listFleetSimulations
      summary: Stored fleet simulations (peak kinematics per occupant), newest first
      description: |
        Written by `collic fleet simulate FLEET --scenario S -o DIR --db DB`: every
        occupant of a fleet simulated in one scenario, its peak kinematics, the
        statistics across the fleet and the fleet's provenance (schema
        collic-fleet-sim/1). Shown on the dashboard's Clusters page.
      parameters:
        - {name: cluster_run, in: query, schema: {type: string}, description: Only simulations of fleets drawn from this cluster run.}
        - {$ref: '#/components/parameters/Limit'}
        - {$ref: '#/components/parameters/Offset'}
      responses:
        '200':
          description: A page of fleet simulations.
          content:
            application/json:
              schema:
                type: object
                required: [items, total, limit, offset]
                properties:
                  items:
                    type: array
                    items: {$ref: '#/components/schemas/FleetSimulation'}
                  total: {type: integer}
                  limit: {type: integer}
                  offset: {type: integer}
        '400': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /fleet-simulations/{id}:
    get:
      tags: [clusters]
      operationId: getFleetSimulation
      summary: One stored fleet simulation
      parameters:
        - {$ref: '#/components/parameters/Id'}
      responses:
        '200':
          description: The simulation.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/FleetSimulation'}
        '404': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /models:
    get:
      tags: [catalog]
      operationId: listModels
      summary: Models on offer
      responses:
        '200':
          description: The models.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelList'}
        default: {$ref: '#/components/responses/Problem'}
  /scenarios:
    get:
      tags: [catalog]
      operationId: listScenarios
      summary: Built-in scenarios (thorax motions)
      responses:
        '200':
          description: The scenarios.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ScenarioList'}
        default: {$ref: '#/components/responses/Problem'}
  /controllers:
    get:
      tags: [catalog]
      operationId: listControllers
      summary: Controllers with their parameter schemas
      responses:
        '200':
          description: The controllers.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ControllerList'}
        default: {$ref: '#/components/responses/Problem'}
  /simulations:
    post:
      tags: [catalog]
      operationId: simulate
      summary: One forward simulation
      security:
        - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/SimulationRequest'}
      responses:
        '200':
          description: The response channels.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/SimulationResult'}
        '400': {$ref: '#/components/responses/Problem'}
        '401': {$ref: '#/components/responses/Problem'}
        '415': {$ref: '#/components/responses/Problem'}
        '422': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /healthz:
    get:
      tags: [operations]
      operationId: healthz
      summary: Liveness and database check
      responses:
        '200':
          description: Healthy.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Health'}
        '503': {$ref: '#/components/responses/Problem'}
        default: {$ref: '#/components/responses/Problem'}
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics
      description: |
        `collic_jobs{status}` (gauge, from the database),
        `collic_jobs_finished_total{status}`, `collic_evaluations_total`
        (rate() gives evaluations/s), `collic_workers`,
        `collic_http_request_duration_seconds{method,route,status}` (histogram).
      responses:
        '200':
          description: Prometheus text format 0.0.4.
          content:
            text/plain:
              schema: {type: string}
        default: {$ref: '#/components/responses/Problem'}
  /openapi.json:
    get:
      tags: [operations]
      operationId: openapi
      summary: This document, as JSON
      responses:
        '200':
          description: The OpenAPI document.
          content:
            application/json:
              schema: {type: object}
        default: {$ref: '#/components/responses/Problem'}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    Id:
      name: id
      in: path
      required: true
      schema: {type: string}
    Limit:
      name: limit
      in: query
      schema: {type: integer, minimum: 1, maximum: 500, default: 50}
    Offset:
      name: offset
      in: query
      schema: {type: integer, minimum: 0, default: 0}
  responses:
    Problem:
      description: An RFC 9457 problem.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
  schemas:
    Problem:
      type: object
      required: [type, title, status, detail]
      properties:
        type: {type: string, description: 'urn:collic:problem:<kind>'}
        title: {type: string}
        status: {type: integer}
        detail: {type: string}
        field: {type: string, description: The first offending field.}
        reason: {type: string, description: What is wrong with it.}
        errors:
          type: array
          items: {$ref: '#/components/schemas/FieldError'}
    FieldError:
      type: object
      required: [field, reason]
      properties:
        field: {type: string, description: 'Path of the field, e.g. window/end_s or trace.'}
        reason: {type: string}
    JobStatus:
      type: string
      enum: [queued, running, succeeded, failed, cancelled]
    CalibrationConfig:
      type: object
      description: |
        The typed calibration request of collic-fit (crates/collic-fit/src/request.rs,
        `CalibrationRequest`): the same type `collic calibrate` builds from its flags.
        Unknown fields are rejected (422 naming the field). At submission the runner
        builds the fit problem from it and the trace with the code the worker runs, so
        a request the worker would reject is a 422 at POST time. Defaults are those of
        `collic calibrate`.
      required: [subject, controller]
      additionalProperties: false
      properties:
        subject: {type: string, pattern: '^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$'}
        controller: {type: string, description: A name from GET /controllers.}
        model: {type: string, description: 'A model id from GET /models (default hyoid-1.2).'}
        scenario:
          description: |
            A built-in scenario name (GET /scenarios) with optional parameters
            (`jari-rear-3.6g:seat_angle_deg=20`), or an inline scenario object in
            the `collic-control` scenario schema (name, description, duration at
            most 30 s, motion.coordinates, output.channels, window; see
            crates/collic-control/scenarios/rear-sled-example.json). Default dil-braking.
          oneOf:
            - {type: string}
            - {type: object}
        objective:
          oneOf:
            - {type: string, enum: [mse, iso18571, cora]}
            - type: object
              required: [kind]
              additionalProperties: false
              properties:
                kind: {type: string, enum: [mse, iso18571, cora]}
        window:
          type: object
          required: [start_s, end_s]
          additionalProperties: false
          description: Inside the trace; default the scenario's window.
          properties:
            start_s: {type: number, minimum: 0, maximum: 3600}
            end_s: {type: number, maximum: 3600}
            step_s: {type: number, exclusiveMinimum: 0}
        channels:
          type: array
          description: Trace columns to compare (or ["all"]); default the scenario's primary channel.
          items: {type: string}
        weights:
          type: array
          description: One per channel.
          items: {type: number, minimum: 0}
        free:
          type: array
          description: Free parameters (default the controller's shared ones).
          items: {type: string}
        bounds:
          type: object
          description: Parameter name -> [lower, upper], lower < upper, inside the schema's range.
          additionalProperties:
            type: array
            items: {type: number}
            minItems: 2
            maxItems: 2
        fixed:
          type: object
          description: Fixed parameter values (not free).
          additionalProperties: {type: number}
        optimiser:
          type: object
          additionalProperties: false
          properties:
            swarm_size: {type: integer, minimum: 1, default: 20, description: At most COLLIC_MAX_SWARM.}
            generations: {type: integer, minimum: 1, default: 100, description: At most COLLIC_MAX_GENERATIONS.}
            max_evaluations: {type: integer, minimum: 1, default: 100000}
            stall: {type: integer, minimum: 0, default: 6}
            tolerance: {type: number, minimum: 0, default: 0.001}
            refine: {type: boolean, default: true}
            refine_iterations: {type: integer, minimum: 0, default: 30}
            dt: {type: number, exclusiveMinimum: 0, maximum: 0.02, description: 'Fine RK4 step (s); default the scenario''s.'}
            search_dt: {type: number, exclusiveMinimum: 0, maximum: 0.02, default: 0.005}
        seed: {type: integer, minimum: 0, default: 1}
        min_stim: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0}
        trace: {$ref: '#/components/schemas/TraceSpec'}
        warm_start: {$ref: '#/components/schemas/WarmStart'}
    WarmStart:
      type: object
      additionalProperties: false
      description: |
        Warm start (issue 16): seed the swarm with known points. The service
        resolves `parameter_set` (a stored set's values) and `cluster_run` +
        `cluster` (that cluster's centroid, its standard deviations as the
        spread, 5 samples unless given) into `points` before the job is
        queued; an unknown id is a 422 naming `warm_start/parameter_set`,
        `warm_start/cluster_run` or `warm_start/cluster`. A least-squares fit
        (MSE objective, smooth controller) then spends less: a swarm of at
        most 3 generations seeded with the points, no delay slices, at most 2
        multi-start searches, one fine search (`full_search: true` keeps the
        cold pipeline and only seeds its swarm).
      properties:
        parameter_set: {type: string, description: A parameter set id.}
        cluster_run: {type: string, description: A cluster run id.}
        cluster: {type: integer, minimum: 0, default: 0, description: The cluster of `cluster_run`.}
        points:
          type: array
          maxItems: 1000
          items: {type: object, additionalProperties: {type: number}}
          description: Points (free parameter -> value); a missing parameter takes the middle of its bounds.
        spread:
          type: object
          additionalProperties: {type: number}
          description: Standard deviation per parameter for `samples`.
        samples: {type: integer, minimum: 0, maximum: 1000, description: 'Points drawn uniformly within +-2 spreads of the first point.'}
        full_search: {type: boolean, default: false}
    TraceSpec:
      type: object
      additionalProperties: false
      description: |
        CSV traces have a header of unit-suffixed names with `time_s` (or
        `time_ms`), then rows of finite numbers with strictly increasing time
        within +-3600 s and values below 1e9 in magnitude (at most
        COLLIC_MAX_TRACE_SAMPLES rows), and a column matching a measured
        channel of the scenario. C3D traces name the head and platform markers
        and the axis; the service derives head displacement in platform
        coordinates.
      properties:
        format: {type: string, enum: [csv, c3d], default: csv}
        content: {type: string, description: 'CSV text (JSON requests only).'}
        name: {type: string, description: Name of the trace in the result's ratings.}
        weight: {type: number, minimum: 0}
        head_marker: {type: string}
        platform_marker: {type: string}
        platform_markers:
          type: array
          items: {type: string}
          minItems: 3
          maxItems: 3
        axis: {type: string, enum: [x, y, z, -x, -y, -z]}
        time_offset_s: {type: number}
        channel: {type: string}
    CalibrationRequest:
      description: A config whose trace.content carries the CSV text.
      allOf:
        - {$ref: '#/components/schemas/CalibrationConfig'}
        - type: object
          required: [trace]
    CalibrationUpload:
      type: object
      required: [config, trace]
      properties:
        config: {type: string, description: A CalibrationConfig as JSON text.}
        trace: {type: string, contentMediaType: application/octet-stream, description: The CSV or C3D file.}
    Accepted:
      type: object
      required: [id, status, url, events_url]
      properties:
        id: {type: string}
        status: {$ref: '#/components/schemas/JobStatus'}
        url: {type: string}
        events_url: {type: string}
    Job:
      type: object
      required: [id, url, subject, controller, status, attempts, max_attempts, cancel_requested, trace_id, created_at, updated_at]
      properties:
        id: {type: string}
        url: {type: string}
        subject: {type: string}
        controller: {type: string}
        status: {$ref: '#/components/schemas/JobStatus'}
        progress:
          type: [object, 'null']
          description: Latest progress event (iteration, evaluations, best_cost, phase, fraction).
        error:
          type: [object, 'null']
          description: '{code, message} when failed.'
        attempts: {type: integer}
        max_attempts: {type: integer}
        cancel_requested: {type: boolean}
        trace_id: {type: string}
        config: {type: object}
        created_at: {type: string, format: date-time}
        started_at: {type: [string, 'null'], format: date-time}
        finished_at: {type: [string, 'null'], format: date-time}
        updated_at: {type: string, format: date-time}
        parameter_set_id: {type: [string, 'null']}
        verdict:
          description: Quality verdict of the stored fit (null until it succeeded, or for fits without one).
          oneOf:
            - {$ref: '#/components/schemas/Verdict'}
            - {type: 'null'}
        stop_reasons:
          description: Why each stage of the fit stopped, in pipeline order (null until it succeeded).
          type: [array, 'null']
          items: {$ref: '#/components/schemas/StopReason'}
        result:
          oneOf:
            - {$ref: '#/components/schemas/ParameterSet'}
            - {type: 'null'}
    JobPage:
      type: object
      required: [items, total, limit, offset]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/Job'}
        total: {type: integer}
        limit: {type: integer}
        offset: {type: integer}
    HistoryEntry:
      type: object
      required: [attempt, iteration, entry, created_at]
      properties:
        attempt: {type: integer}
        iteration: {type: integer}
        best_cost: {type: [number, 'null']}
        entry: {type: object}
        created_at: {type: string, format: date-time}
    History:
      type: object
      required: [job_id, items]
      properties:
        job_id: {type: string}
        items:
          type: array
          items: {$ref: '#/components/schemas/HistoryEntry'}
    Subject:
      type: object
      required: [id, metadata, created_at]
      properties:
        id: {type: string}
        label: {type: [string, 'null']}
        metadata: {type: object}
        created_at: {type: string, format: date-time}
    SubjectPage:
      type: object
      required: [items, total, limit, offset]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/Subject'}
        total: {type: integer}
        limit: {type: integer}
        offset: {type: integer}
    SubjectDetail:
      allOf:
        - {$ref: '#/components/schemas/Subject'}
        - type: object
          required: [traces, parameter_sets]
          properties:
            traces:
              type: array
              items: {$ref: '#/components/schemas/Trace'}
            parameter_sets:
              type: array
              items: {$ref: '#/components/schemas/ParameterSet'}
    Trace:
      type: object
      required: [id, format, sha256, size_bytes, created_at]
      properties:
        id: {type: string}
        format: {type: string, enum: [csv, c3d, json]}
        filename: {type: [string, 'null']}
        sha256: {type: string}
        size_bytes: {type: integer}
        created_at: {type: string, format: date-time}
    ParameterSet:
      type: object
      required: [id, source, controller, parameters, model_id, model_version, collic_version, provenance, created_at]
      properties:
        id: {type: string}
        subject: {type: [string, 'null']}
        job_id: {type: [string, 'null'], description: The job that fitted it (a job stores at most one set).}
        source: {type: string, enum: [calibration, import]}
        controller: {type: string}
        parameters:
          type: object
          additionalProperties: {type: number}
        cost: {type: [number, 'null']}
        ratings: {type: [object, array, 'null']}
        uncertainty: {type: [object, array, 'null']}
        model_id: {type: string}
        model_version: {type: string}
        seed: {type: [integer, 'null']}
        collic_version: {type: string}
        provenance:
          type: object
          description: |
            How it was fitted. Calibrations carry `settings`, `evaluations`,
            `wall_time`, `cpu_time_s`, `threads`, `stages` (each stage with its
            solver, stop reason, iterations, simulations, best cost) and `curves`.
        verdict:
          description: Quality verdict of the fit (null for imports and older sets).
          oneOf:
            - {$ref: '#/components/schemas/Verdict'}
            - {type: 'null'}
        quality:
          oneOf:
            - {$ref: '#/components/schemas/Quality'}
            - {type: 'null'}
        created_at: {type: string, format: date-time}
    Verdict:
      type: string
      enum: [good, suspect, poor]
      description: |
        good: every check passed; suspect: usable with care (see the reasons);
        poor: do not use (cluster runs can exclude it with
        filter.exclude_verdicts). Judged from the data, never from a truth.
    Quality:
      type: object
      required: [verdict, reasons]
      description: |
        The fit's quality: the residual rms of every target against the
        trace's noise estimate (high-frequency content), parameters on
        bounds, identifiability (correlated pairs, condition number,
        standard errors), convergence of the last search, distinct
        parameter sets fitting as well, cancellation.
      properties:
        verdict: {$ref: '#/components/schemas/Verdict'}
        reasons:
          type: array
          items:
            type: object
            required: [code, severity, message]
            properties:
              code: {type: string, description: 'residual, at_bound, correlation, condition, std_error, hessian, convergence, alternative, cancelled, no_noise_estimate'}
              severity: {$ref: '#/components/schemas/Verdict'}
              message: {type: string}
        residuals:
          type: array
          items:
            type: object
            properties:
              case: {type: string}
              channel: {type: string}
              unit: {type: string}
              rms: {type: number}
              noise_std: {type: [number, 'null']}
              ratio: {type: [number, 'null']}
        condition: {type: [number, 'null']}
    StopReason:
      type: object
      required: [stage, reason]
      properties:
        stage: {type: string, description: 'swarm, delay_slices, multi_start, restart, smoothing_continuation (reflex), space_mapping, fine'}
        reason:
          type: string
          enum: [budget, stagnation, tolerance, iterations, cancelled, skipped, resumed_from]
          description: 'resumed_from: the stage was done entirely by an earlier attempt of the job and restored from its checkpoint (`stop` is the stop that attempt recorded).'
        stop: {type: string, description: 'The detailed stop (max_evaluations, stagnation, function_tolerance, step_tolerance, gradient, line_search, target_cost, max_generations, cancelled, disabled).'}
    ParameterSetPage:
      type: object
      required: [items, total, limit, offset]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/ParameterSet'}
        total: {type: integer}
        limit: {type: integer}
        offset: {type: integer}
    ParameterSetImport:
      type: object
      required: [controller, parameters, model_id, model_version, provenance]
      properties:
        subject: {type: string}
        controller: {type: string}
        parameters:
          type: object
          minProperties: 1
          additionalProperties: {type: number}
        cost: {type: number, minimum: 0}
        ratings: {type: [object, array]}
        uncertainty: {type: [object, array]}
        model_id: {type: string}
        model_version: {type: string}
        seed: {type: integer, minimum: 0}
        collic_version: {type: string}
        provenance: {type: object, minProperties: 1}
    ModelInfo:
      type: object
      required: [id, version]
      properties:
        id: {type: string}
        version: {type: string}
        description: {type: string}
    ModelList:
      type: object
      required: [items]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/ModelInfo'}
    ScenarioInfo:
      type: object
      required: [name, duration_s]
      properties:
        name: {type: string}
        description: {type: string}
        duration_s: {type: number}
    ScenarioList:
      type: object
      required: [items]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/ScenarioInfo'}
    ParameterInfo:
      type: object
      required: [name, unit, lower, upper]
      properties:
        name: {type: string}
        unit: {type: string}
        lower: {type: number}
        upper: {type: number}
        description: {type: string}
    ControllerInfo:
      type: object
      required: [name, description, parameters]
      properties:
        name: {type: string}
        description: {type: string}
        parameters:
          type: array
          items: {$ref: '#/components/schemas/ParameterInfo'}
    ControllerList:
      type: object
      required: [items]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/ControllerInfo'}
    SimulationRequest:
      type: object
      description: |
        One forward simulation (collic-control `SimulationRequest`), the run of
        `collic simulate --scenario S --controller C --param ...` (same channels
        to 1e-9). Unknown fields are rejected.
      required: [controller]
      additionalProperties: false
      properties:
        controller: {type: string, description: 'A name from GET /controllers (not table).'}
        parameters:
          type: object
          additionalProperties: {type: number}
        model: {type: string, description: 'A model id (default hyoid-1.2).'}
        scenario:
          description: A built-in name (with optional `:k=v` parameters) or an inline scenario object; default dil-braking.
          oneOf:
            - {type: string}
            - {type: object}
        duration_s: {type: number, exclusiveMinimum: 0, maximum: 30, description: Default the scenario's; at most 30 s.}
        channels: {type: string, enum: [minimal, default, all], default: default}
    SimulationResult:
      type: object
      required: [rows, channels]
      description: Every recorded channel, then the scenario's measured channels as `scenario_<name>`.
      properties:
        rows: {type: integer}
        channels:
          type: object
          additionalProperties:
            type: array
            items: {type: number}
    ClusterRequest:
      type: object
      required: [controller]
      additionalProperties: false
      properties:
        controller: {type: string}
        k:
          oneOf:
            - {type: string, enum: [auto]}
            - {type: integer, minimum: 1}
        k_min: {type: integer, minimum: 2, default: 2}
        k_max: {type: integer, minimum: 2, maximum: 50, default: 8}
        method: {type: string, enum: [kmeans, gmm], default: kmeans}
        normalise: {type: string, enum: [bounds, zscore], default: bounds}
        seed: {type: integer, minimum: 0, default: 1}
        filter: {$ref: '#/components/schemas/ClusterFilter'}
    ClusterFilter:
      type: object
      additionalProperties: false
      description: |
        null fields do not filter. scenario matches provenance.scenario,
        provenance.config.scenario or the fitting job's config; tag matches
        provenance.tag or an entry of provenance.tags; max_cost keeps sets with a
        cost at most this; since/until bound created_at; exclude_verdicts
        leaves out sets with these quality verdicts (["poor"]: only usable
        fits; sets without a verdict are kept).
      properties:
        scenario: {type: [string, 'null']}
        model: {type: [string, 'null']}
        tag: {type: [string, 'null']}
        max_cost: {type: [number, 'null']}
        since: {type: [string, 'null'], format: date-time}
        until: {type: [string, 'null'], format: date-time}
        exclude_verdicts:
          type: array
          items: {$ref: '#/components/schemas/Verdict'}
    ClusterConfig:
      type: object
      description: The request as resolved (defaults filled), with the ids of the input sets.
      required: [controller, k, k_min, k_max, method, normalise, seed, filter, input_sets]
      properties:
        controller: {type: string}
        k:
          oneOf:
            - {type: string, enum: [auto]}
            - {type: integer}
        k_min: {type: integer}
        k_max: {type: integer}
        method: {type: string, enum: [kmeans, gmm]}
        normalise: {type: string, enum: [bounds, zscore]}
        seed: {type: integer}
        filter: {$ref: '#/components/schemas/ClusterFilter'}
        input_sets:
          type: array
          items: {type: string}
        skipped_sets:
          type: array
          description: Matching sets lacking one of the controller's parameters.
          items: {type: string}
    ClusterRun:
      type: object
      required: [id, created_at, config, result]
      properties:
        id: {type: string}
        created_at: {type: string, format: date-time}
        config: {$ref: '#/components/schemas/ClusterConfig'}
        result: {$ref: '#/components/schemas/ClusterResult'}
    ClusterRunPage:
      type: object
      required: [items, total, limit, offset]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/ClusterRun'}
        total: {type: integer}
        limit: {type: integer}
        offset: {type: integer}
    ClusterParameter:
      type: object
      required: [name, unit, lo, hi]
      properties:
        name: {type: string}
        unit: {type: string}
        lo: {type: number, description: Controller lower bound.}
        hi: {type: number, description: Controller upper bound.}
    Spread:
      type: object
      required: [std, min, max, p05, p25, p50, p75, p95]
      description: Member statistics in real units; sample std (0 for one member); percentiles by linear interpolation.
      properties:
        std: {type: number}
        min: {type: number}
        max: {type: number}
        p05: {type: number}
        p25: {type: number}
        p50: {type: number}
        p75: {type: number}
        p95: {type: number}
    FuzzyNumber:
      type: object
      required: [min, mode, max, alpha_cuts]
      description: Triangular fuzzy number; min/max are the members' extremes, mode the centroid clipped into [min, max].
      properties:
        min: {type: number}
        mode: {type: number}
        max: {type: number}
        alpha_cuts:
          type: array
          description: Cuts at alpha 0, 0.5, 1 ([min + a (mode - min), max - a (max - mode)]).
          items:
            type: object
            required: [alpha, lo, hi]
            properties:
              alpha: {type: number}
              lo: {type: number}
              hi: {type: number}
    Cluster:
      type: object
      required: [index, size, members, centroid, spread, fuzzy, silhouette]
      properties:
        index: {type: integer, description: 0 is the largest cluster (ties by smallest member id).}
        size: {type: integer}
        members:
          type: array
          items: {type: string}
        centroid:
          type: object
          description: Mean of the members per parameter, real units.
          additionalProperties: {type: number}
        spread:
          type: object
          additionalProperties: {$ref: '#/components/schemas/Spread'}
        fuzzy:
          type: object
          additionalProperties: {$ref: '#/components/schemas/FuzzyNumber'}
        silhouette: {type: number}
    ClusterResult:
      type: object
      description: Schema collic-clusters/1. Outliers (negative silhouette, or distance to the centroid beyond Q3 + 3 IQR of the cluster's distances) stay assigned and counted.
      required: [schema, controller, model_id, model_version, normalise, method, seed, n_sets, parameters, k, silhouette, k_scores, clusters, outliers]
      properties:
        schema: {type: string, enum: [collic-clusters/1]}
        controller: {type: string}
        model_id: {type: string, description: Model id of the sets (comma-joined when they differ).}
        model_version: {type: string}
        normalise: {type: string, enum: [bounds, zscore]}
        method: {type: string, enum: [kmeans, gmm]}
        seed: {type: integer}
        n_sets: {type: integer}
        parameters:
          type: array
          items: {$ref: '#/components/schemas/ClusterParameter'}
        k: {type: integer}
        silhouette: {type: number, description: Mean silhouette over all sets (0 when k = 1).}
        k_scores:
          type: array
          items:
            type: object
            required: [k, silhouette]
            properties:
              k: {type: integer}
              silhouette: {type: number}
        clusters:
          type: array
          items: {$ref: '#/components/schemas/Cluster'}
        outliers:
          type: array
          items: {type: string}
        points:
          type: array
          description: Every input set with its cluster (absent in lists and exports).
          items:
            type: object
            required: [pset_id, subject_id, values, cluster]
            properties:
              pset_id: {type: string}
              subject_id: {type: [string, 'null']}
              values:
                type: object
                additionalProperties: {type: number}
              cluster: {type: integer}
    FleetExport:
      type: object
      description: Schema collic-fleet/2, the ClusterResult fields (without points) plus fleet_seed, provenance, sampling and the occupants.
      required: [schema, controller, model_id, model_version, normalise, method, seed, fleet_seed, n_sets, parameters, k, silhouette, k_scores, clusters, outliers, provenance, sampling, fleet]
      properties:
        schema: {type: string, enum: [collic-fleet/2]}
        controller: {type: string}
        model_id: {type: string}
        model_version: {type: string}
        normalise: {type: string, enum: [bounds, zscore]}
        method: {type: string, enum: [kmeans, gmm]}
        seed: {type: integer}
        fleet_seed: {type: integer}
        n_sets: {type: integer}
        parameters:
          type: array
          items: {$ref: '#/components/schemas/ClusterParameter'}
        k: {type: integer}
        silhouette: {type: number}
        k_scores:
          type: array
          items: {type: object}
        clusters:
          type: array
          items: {$ref: '#/components/schemas/Cluster'}
        outliers:
          type: array
          items: {type: string}
        provenance:
          type: object
          required: [collic_version, cluster_run]
          properties:
            collic_version: {type: string}
            cluster_run:
              type: object
              required: [id, config]
              properties:
                id: {type: [string, 'null'], description: The stored run; null for a clustering computed for this export.}
                created_at: {type: [string, 'null'], format: date-time}
                config: {type: object, description: 'The run''s resolved settings, including input_sets.'}
        sampling:
          type: object
          required: [method, support, seed, clusters]
          properties:
            method: {type: string, enum: [copula, independent]}
            support: {type: string}
            seed: {type: integer}
            clusters:
              type: array
              items:
                type: object
                required: [cluster, fuzzy]
                properties:
                  cluster: {type: integer}
                  fuzzy: {type: object, description: The fuzzy number sampled per parameter (support as chosen).}
                  correlation:
                    type: array
                    description: Copula correlation of the members' normal scores (parameters in order).
                    items: {type: array, items: {type: number}}
                  shrinkage: {type: number, description: Weight of the identity mixed in to make it positive definite.}
        fleet:
          type: array
          items:
            type: object
            required: [occupant, cluster, values]
            properties:
              occupant: {type: integer, minimum: 1}
              cluster: {type: integer}
              values:
                type: object
                description: Parameter values inside the controller bounds.
                additionalProperties: {type: number}
    CampaignUpload:
      type: object
      properties:
        manifest: {type: string, description: A CampaignManifest as JSON text.}
        files: {type: string, contentMediaType: application/octet-stream, description: 'A trace file (repeatable; its filename is its name in the manifest).'}
        archive: {type: string, contentMediaType: application/octet-stream, description: 'One .zip, .tar.gz, .tgz or .tar of trace files (and optionally manifest.json).'}
    CampaignManifest:
      type: object
      required: [controllers, files]
      additionalProperties: false
      properties:
        name: {type: string, maxLength: 200}
        controllers:
          type: array
          minItems: 1
          maxItems: 10
          items: {type: string}
          description: One job per file and controller.
        config:
          type: object
          description: 'The job template: a CalibrationConfig without subject, controller and trace content (trace settings such as C3D markers may be given).'
        controller_config:
          type: object
          additionalProperties: {type: object}
          description: Per controller, config fields merged over `config` (free parameters, bounds, ...).
        files:
          description: 'The files with their subjects: [{file, subject, trace?}] or {file: subject}; at most 1000.'
          oneOf:
            - type: array
              maxItems: 1000
              items:
                type: object
                required: [file, subject]
                properties:
                  file: {type: string}
                  subject: {type: string}
                  trace: {type: object, description: Trace settings of this file (format, C3D markers).}
            - type: object
              additionalProperties: {type: string}
        cluster:
          description: 'Cluster the campaign''s parameter sets (per controller) once every job has ended: true, or settings {k, k_min, k_max, method, normalise, seed}; false/null: no.'
          oneOf:
            - {type: boolean}
            - {type: 'null'}
            - type: object
              properties:
                k: {oneOf: [{type: integer, minimum: 1}, {type: string, enum: [auto]}]}
                k_min: {type: integer, minimum: 2}
                k_max: {type: integer, minimum: 2}
                method: {type: string, enum: [kmeans, gmm]}
                normalise: {type: string, enum: [bounds, zscore]}
                seed: {type: integer, minimum: 0}
    CampaignFile:
      type: object
      required: [file, subject, format, bytes]
      properties:
        file: {type: string}
        subject: {type: string}
        format: {type: string, enum: [csv, nbdl, c3d]}
        bytes: {type: integer}
        problem: {type: [string, 'null'], description: Why the file is not a readable trace (its jobs failed at submission).}
    CampaignAccepted:
      type: object
      required: [id, url, jobs, queued, failed_at_submit, files]
      properties:
        id: {type: string}
        url: {type: string}
        jobs: {type: integer}
        queued: {type: integer}
        failed_at_submit:
          type: array
          items: {$ref: '#/components/schemas/CampaignFailure'}
        files:
          type: array
          items: {$ref: '#/components/schemas/CampaignFile'}
        manifest: {$ref: '#/components/schemas/CampaignManifest'}
    CampaignFailure:
      type: object
      required: [file, subject, controller, reason]
      properties:
        job_id: {type: string}
        file: {type: string}
        subject: {type: string}
        controller: {type: string}
        status: {$ref: '#/components/schemas/JobStatus'}
        code: {type: [string, 'null']}
        reason: {type: string, description: Names the file.}
    CampaignJob:
      type: object
      required: [id, url, file, subject, controller, status, attempts, fraction]
      properties:
        id: {type: string}
        url: {type: string}
        file: {type: string}
        subject: {type: string}
        controller: {type: string}
        status: {$ref: '#/components/schemas/JobStatus'}
        attempts: {type: integer}
        fraction: {type: number, minimum: 0, maximum: 1}
        phase: {}
        best_cost: {}
        evaluations: {}
        parameter_set_id: {type: [string, 'null']}
        error: {type: [object, 'null']}
    Campaign:
      type: object
      required: [id, url, status, controllers, created_at, total, finished, counts, progress, jobs, failures, files, cluster]
      properties:
        id: {type: string}
        url: {type: string}
        name: {type: [string, 'null']}
        status: {type: string, enum: [queued, running, done]}
        controllers: {type: array, items: {type: string}}
        created_at: {type: string, format: date-time}
        total: {type: integer}
        finished: {type: integer}
        counts:
          type: object
          required: [queued, running, succeeded, failed, cancelled]
          additionalProperties: {type: integer}
        progress: {type: number, minimum: 0, maximum: 1}
        jobs:
          type: array
          items: {$ref: '#/components/schemas/CampaignJob'}
        failures:
          type: array
          items: {$ref: '#/components/schemas/CampaignFailure'}
        files:
          type: array
          items: {$ref: '#/components/schemas/CampaignFile'}
        cluster:
          type: object
          required: [state]
          properties:
            state: {type: string, enum: [none, pending, running, done]}
            settings: {type: [object, 'null']}
            runs:
              type: [object, 'null']
              description: 'Per controller: {cluster_run_id, url, n_sets, k, silhouette, parameters, points, clusters} or {error}.'
    CampaignSummary:
      type: object
      required: [id, url, controllers, files, jobs, finished, counts, cluster_state, created_at]
      properties:
        id: {type: string}
        url: {type: string}
        name: {type: [string, 'null']}
        controllers: {type: array, items: {type: string}}
        files: {type: integer}
        jobs: {type: integer, description: Jobs of the campaign (files x controllers).}
        finished: {type: integer, description: Jobs that ended (succeeded, failed or cancelled).}
        counts:
          type: object
          description: Jobs by status.
          required: [queued, running, succeeded, failed, cancelled]
          additionalProperties: {type: integer}
        cluster_state: {type: string}
        created_at: {type: string, format: date-time}
    CampaignPage:
      type: object
      required: [items, total, limit, offset]
      properties:
        items:
          type: array
          items: {$ref: '#/components/schemas/CampaignSummary'}
        total: {type: integer}
        limit: {type: integer}
        offset: {type: integer}
    FleetSimulation:
      type: object
      required: [id, created_at, cluster_run, controller, scenario, n_occupants, summary]
      properties:
        id: {type: string}
        created_at: {type: string, format: date-time}
        cluster_run: {type: [string, 'null']}
        controller: {type: string}
        scenario: {type: string}
        n_occupants: {type: integer}
        summary:
          type: object
          description: Schema collic-fleet-sim/1.
          required: [schema, scenario, controller, model_id, metrics, occupants]
          properties:
            schema: {type: string, enum: [collic-fleet-sim/1]}
            scenario: {type: string}
            controller: {type: string}
            model_id: {type: string}
            provenance: {type: object, description: 'The fleet''s: cluster run, sampling, support, seed, collic version.'}
            metrics:
              type: array
              description: Per peak quantity, name, unit and statistics across the fleet.
              items:
                type: object
                required: [name, unit]
                properties:
                  name: {type: string}
                  unit: {type: string}
                  min: {type: [number, 'null']}
                  p05: {type: [number, 'null']}
                  p25: {type: [number, 'null']}
                  p50: {type: [number, 'null']}
                  p75: {type: [number, 'null']}
                  p95: {type: [number, 'null']}
                  max: {type: [number, 'null']}
                  mean: {type: [number, 'null']}
            occupants:
              type: array
              items:
                type: object
                required: [occupant, cluster, status, peaks]
                properties:
                  occupant: {type: integer}
                  cluster: {type: integer}
                  status: {type: string, description: ok, or why the run failed (diverged at t = ...).}
                  peaks: {type: object, additionalProperties: {type: [number, 'null']}}
            wall_s: {type: number}
            occupants_per_s: {type: number}
    Health:
      type: object
      required: [status, database, workers, version]
      properties:
        status: {type: string, enum: [ok]}
        database: {type: string}
        workers: {type: integer}
        version: {type: string}
