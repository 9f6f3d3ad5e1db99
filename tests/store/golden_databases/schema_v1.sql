BEGIN TRANSACTION;
CREATE TABLE "bfc_migrations" (
   "version" INTEGER PRIMARY KEY,
   "name" TEXT,
   "applied_at" TEXT
);
INSERT INTO "bfc_migrations" VALUES(1,'initial schema','2027-01-01T00:00:00.000Z');
CREATE TABLE "checkpoints" (
   "run_id" INTEGER PRIMARY KEY REFERENCES "runs"("id"),
   "step" INTEGER,
   "created_at" TEXT,
   "state" BLOB
);
INSERT INTO "checkpoints" VALUES(1,5,'2027-01-01T00:00:00.000Z',X'636865636B706F696E74206F662072756E2030202861207374616E642D696E29');
INSERT INTO "checkpoints" VALUES(2,4,'2027-01-01T00:00:00.000Z',X'636865636B706F696E74206F662072756E2031202861207374616E642D696E29');
INSERT INTO "checkpoints" VALUES(3,3,'2027-01-01T00:00:00.000Z',X'636865636B706F696E74206F662072756E2032202861207374616E642D696E29');
CREATE TABLE "evaluations" (
   "run_id" INTEGER PRIMARY KEY REFERENCES "runs"("id"),
   "episodes" INTEGER,
   "mean_return" REAL,
   "sd_return" REAL,
   "created_at" TEXT
);
INSERT INTO "evaluations" VALUES(1,3,12.5,0.75,'2027-01-01T00:00:00.000Z');
CREATE TABLE "events" (
   "id" INTEGER PRIMARY KEY,
   "experiment_id" TEXT,
   "time" TEXT,
   "kind" TEXT,
   "worker_id" TEXT,
   "run_id" INTEGER,
   "detail" TEXT
);
INSERT INTO "events" VALUES(1,'egolden','2027-01-01T00:00:00.000Z','worker_joined','w1',NULL,'w1 (2 threads)');
INSERT INTO "events" VALUES(2,'egolden','2027-01-01T00:00:00.000Z','batch_requeued','w1',2,'deadline passed');
INSERT INTO "events" VALUES(3,'egolden','2027-01-01T00:00:00.000Z','run_failed',NULL,3,'step 3: ValueError(''a test failure'')');
CREATE TABLE "experiments" (
   "id" TEXT PRIMARY KEY,
   "created_at" TEXT,
   "command" TEXT,
   "code_version" TEXT,
   "host" TEXT
);
INSERT INTO "experiments" VALUES('egolden','2027-01-01T00:00:00.000Z','bfc-coordinator start golden','golden','golden-host');
CREATE TABLE "generations" (
   "run_id" INTEGER REFERENCES "runs"("id"),
   "generation" INTEGER,
   "score" REAL,
   "trace_lambda" REAL,
   "mean_fitness" REAL,
   "best_fitness" REAL,
   "mean_return" REAL,
   "best_return" REAL,
   "critic_f" REAL,
   "critic_error" REAL,
   "train_seconds" REAL,
   PRIMARY KEY ("run_id", "generation")
);
INSERT INTO "generations" VALUES(1,0,10.0,NULL,5.0,10.25,9.0,11.0,NULL,NULL,0.125);
INSERT INTO "generations" VALUES(1,1,11.0,NULL,5.5,11.25,10.0,12.0,NULL,NULL,0.125);
INSERT INTO "generations" VALUES(1,2,12.0,NULL,6.0,12.25,11.0,13.0,NULL,NULL,0.125);
INSERT INTO "generations" VALUES(1,3,13.0,NULL,6.5,13.25,12.0,14.0,NULL,NULL,0.125);
INSERT INTO "generations" VALUES(2,0,20.0,NULL,10.0,20.25,19.0,21.0,5.0,0.0625,0.125);
INSERT INTO "generations" VALUES(2,1,21.0,NULL,10.5,21.25,20.0,22.0,5.25,0.0625,0.125);
INSERT INTO "generations" VALUES(2,2,22.0,NULL,11.0,22.25,21.0,23.0,5.5,0.0625,0.125);
INSERT INTO "generations" VALUES(3,0,30.0,0.5,15.0,30.25,29.0,31.0,7.5,0.0625,0.125);
INSERT INTO "generations" VALUES(3,1,31.0,0.5,15.5,31.25,30.0,32.0,7.75,0.0625,0.125);
CREATE TABLE "runs" (
   "id" INTEGER PRIMARY KEY,
   "experiment_id" TEXT REFERENCES "experiments"("id"),
   "variant" TEXT NOT NULL,
   "seed" INTEGER NOT NULL,
   "sensing" TEXT NOT NULL,
   "generations" INTEGER NOT NULL,
   "generations_done" INTEGER,
   "status" TEXT NOT NULL,
   "config" TEXT,
   "code_version" TEXT,
   "created_at" TEXT,
   "updated_at" TEXT,
   "finished_at" TEXT
);
INSERT INTO "runs" VALUES(1,'egolden','no_critic',1,'published',4,4,'completed','{"evaluation_episodes": 3, "generations": 4, "seed": 1, "sensing": 0, "variant": "no_critic"}','golden','2027-01-01T00:00:00.000Z','2027-01-01T00:00:00.000Z','2027-01-01T00:00:00.000Z');
INSERT INTO "runs" VALUES(2,'egolden','stepwise',2,'published',6,3,'running','{"evaluation_episodes": 3, "generations": 6, "seed": 2, "sensing": 0, "variant": "stepwise"}','golden','2027-01-01T00:00:00.000Z','2027-01-01T00:00:00.000Z',NULL);
INSERT INTO "runs" VALUES(3,'egolden','bidi_ens_td_lambda',3,'published',6,2,'failed','{"evaluation_episodes": 3, "generations": 6, "seed": 3, "sensing": 0, "variant": "bidi_ens_td_lambda"}','golden','2027-01-01T00:00:00.000Z','2027-01-01T00:00:00.000Z',NULL);
CREATE INDEX "idx_runs_experiment_id"
    ON "runs" ("experiment_id");
COMMIT;
