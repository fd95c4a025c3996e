-- Cluster runs are listed per controller (GET /clusters?controller=pd).
ALTER TABLE cluster_runs ADD COLUMN controller TEXT NOT NULL DEFAULT '';
CREATE INDEX cluster_runs_controller ON cluster_runs(controller, created_at);
