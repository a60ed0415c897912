-- The PostgreSQL ledger, version 1: the same tables as the SQLite ledger's version 3, with the
-- database owning the invariants the service relies on:
--   * one charge per (account, idempotency key): the UNIQUE constraint on charges;
--   * hard budgets: every charge locks its account and run rows (stagger_charge below) and the
--     CHECK constraints refuse any write that would take spent above budget or cap;
--   * idempotency keys in flight on any replica: key_claims.

CREATE TABLE accounts (
    account_id text PRIMARY KEY,
    name text NOT NULL,
    budget bigint NOT NULL CHECK (budget >= 0),
    spent bigint NOT NULL DEFAULT 0 CHECK (spent >= 0 AND spent <= budget),
    offline_price bigint CHECK (offline_price >= 0),
    interactive_price bigint CHECK (interactive_price >= 0),
    created_at_ms bigint NOT NULL
);

CREATE TABLE api_keys (
    key_id text PRIMARY KEY,
    account_id text NOT NULL REFERENCES accounts(account_id),
    key_hash text NOT NULL UNIQUE,
    label text NOT NULL DEFAULT '',
    created_at_ms bigint NOT NULL,
    revoked_at_ms bigint
);
CREATE INDEX api_keys_by_account ON api_keys(account_id, created_at_ms, key_id);

-- The initial budget's row has the empty idempotency key, which no client's top-up can have.
CREATE TABLE topups (
    account_id text NOT NULL REFERENCES accounts(account_id),
    idempotency_key text NOT NULL,
    amount bigint NOT NULL CHECK (amount >= 0),
    created_at_ms bigint NOT NULL,
    PRIMARY KEY (account_id, idempotency_key)
);

CREATE TABLE runs (
    run_id text PRIMARY KEY,
    account_id text NOT NULL REFERENCES accounts(account_id),
    expert text NOT NULL,
    environment text NOT NULL,
    offline_price bigint NOT NULL,
    interactive_price bigint NOT NULL,
    budget_cap bigint CHECK (budget_cap >= 0),
    spent bigint NOT NULL DEFAULT 0 CHECK (spent >= 0 AND (budget_cap IS NULL OR spent <= budget_cap)),
    closed boolean NOT NULL DEFAULT false,
    label text NOT NULL,
    created_at_ms bigint NOT NULL
);
CREATE INDEX runs_by_account ON runs(account_id, created_at_ms, run_id);

-- A charge row is also its idempotency record (key, payload hash, the response to replay).
CREATE TABLE charges (
    entry_id bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    run_id text NOT NULL REFERENCES runs(run_id),
    account_id text NOT NULL REFERENCES accounts(account_id),
    kind text NOT NULL CHECK (kind IN ('offline', 'interactive')),
    count bigint NOT NULL CHECK (count >= 0),
    unit_price bigint NOT NULL CHECK (unit_price >= 0),
    amount bigint NOT NULL CHECK (amount >= 0),
    idempotency_key text NOT NULL,
    payload_hash text NOT NULL,
    created_at_ms bigint NOT NULL,
    response bytea NOT NULL,
    UNIQUE (account_id, idempotency_key)
);
CREATE INDEX charges_by_run ON charges(run_id, entry_id);
CREATE INDEX charges_by_account ON charges(account_id, created_at_ms);

-- Idempotency keys being processed, by the replica whose claims connection (holder_pid,
-- holder_start) took them. Unlogged: a claim protects work in progress and nothing that was
-- delivered, so it needs no WAL and no fsync; a crash of the database empties the table, and every
-- replica's claims connection with it. A claim whose holder connection is gone, or that is older
-- than the claimer's time limit, is stale and may be taken over.
CREATE UNLOGGED TABLE key_claims (
    account_id text NOT NULL,
    idempotency_key text NOT NULL,
    holder_pid integer NOT NULL,
    holder_start timestamptz NOT NULL,
    claimed_at timestamptz NOT NULL,
    PRIMARY KEY (account_id, idempotency_key)
);

-- Applies a group of charges in array order, in the caller's transaction, and returns one row per
-- charge (i is its 0-based index). The caller sorts a group by (account, run). For each charge,
-- with the same outcomes as the SQLite ledger:
--   1. a key charged before replays ('replayed', with the first charge's record) or is refused
--      ('mismatch') when its payload differs;
--   2. an unknown run or one of another account ('no_run'), a closed run ('closed'), a charge above
--      what the account ('account_budget') or the run cap ('run_budget') leaves is refused, with
--      what is left in `remaining`; p_amount < 0 means "more than any budget";
--   3. otherwise it is inserted; if another transaction committed the same key meanwhile, the
--      insert does nothing and step 1's answer is given instead. A key repeated within the group
--      is answered as its first occurrence's retry would be.
-- The group is set-based where it can be: one statement releases the keys' claims (key_claims),
-- one finds the keys charged before, two lock every account and then every run of the group (FOR
-- NO KEY UPDATE, which foreign-key checks of concurrent inserts do not wait for) in sorted order,
-- so that all groups on all replicas take locks in one global order and cannot deadlock; the
-- budgets are then checked in memory against the locked rows, one statement inserts the accepted
-- charges, and two add the group's spending to its accounts and runs. Refusals write nothing, so a
-- refused charge never aborts the group.
CREATE FUNCTION stagger_charge(
    p_run text[], p_account text[], p_kind text[], p_count bigint[], p_price bigint[],
    p_amount bigint[], p_key text[], p_hash text[], p_at bigint[], p_response bytea[])
RETURNS TABLE (i integer, outcome text, entry_id bigint, amount bigint, remaining bigint,
               payload_hash text, response bytea)
LANGUAGE plpgsql AS $$
#variable_conflict use_column
DECLARE
    n integer := coalesce(array_length(p_run, 1), 0);
    k integer;
    v_outcome text[] := array_fill(NULL::text, ARRAY[n]);
    v_remaining bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_entry bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_hash text[] := array_fill(NULL::text, ARRAY[n]);
    v_response bytea[] := array_fill(NULL::bytea, ARRAY[n]);
    v_amount bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_accepted integer[] := ARRAY[]::integer[];
    v_inserted integer[] := ARRAY[]::integer[];
    v_later integer[] := ARRAY[]::integer[];
    prior record;
    cur_account text := NULL;
    account_left bigint;
    cur_run text := NULL;
    run_owner text;
    run_closed boolean;
    run_left bigint;
BEGIN
    IF n = 0 THEN
        RETURN;
    END IF;
    -- Whatever the outcome, a key is no longer in flight once its charge is decided.
    DELETE FROM key_claims kc USING unnest(p_account, p_key) AS u(a, k)
        WHERE kc.account_id = u.a AND kc.idempotency_key = u.k;
    -- Keys charged before.
    FOR prior IN
        SELECT u.ord AS j, c.payload_hash AS h, c.response AS r, c.amount AS a
        FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, k, ord)
        JOIN charges c ON c.account_id = u.a AND c.idempotency_key = u.k
    LOOP
        IF prior.h = p_hash[prior.j] THEN
            v_outcome[prior.j] := 'replayed';
            v_hash[prior.j] := prior.h; v_response[prior.j] := prior.r; v_amount[prior.j] := prior.a;
        ELSE
            v_outcome[prior.j] := 'mismatch';
        END IF;
    END LOOP;
    -- A key asked for twice in one group: the later ones are answered after the insert, from the
    -- first one's row.
    FOR prior IN
        SELECT d.ord AS j FROM (
            SELECT u.ord, row_number() OVER (PARTITION BY u.a, u.k ORDER BY u.ord) AS nth
            FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, k, ord)) d
        WHERE d.nth > 1
    LOOP
        IF v_outcome[prior.j] IS NULL THEN
            v_outcome[prior.j] := 'later';
            v_later := v_later || prior.j::integer;
        END IF;
    END LOOP;
    -- Every account, then every run, of the group, in sorted order.
    PERFORM 1 FROM accounts a WHERE a.account_id = ANY (p_account)
        ORDER BY a.account_id FOR NO KEY UPDATE;
    PERFORM 1 FROM runs r WHERE r.run_id = ANY (p_run) ORDER BY r.run_id FOR NO KEY UPDATE;
    -- The budgets, checked in memory against the locked rows (the group is sorted by account,
    -- then run).
    FOR k IN 1..n LOOP
        CONTINUE WHEN v_outcome[k] IS NOT NULL;
        IF cur_account IS DISTINCT FROM p_account[k] THEN
            cur_account := p_account[k];
            SELECT a.budget - a.spent INTO account_left FROM accounts a
                WHERE a.account_id = cur_account;
            cur_run := NULL;
        END IF;
        IF cur_run IS DISTINCT FROM p_run[k] THEN
            cur_run := p_run[k];
            -- run_left stays NULL for a run without a cap (greatest() would skip the NULL).
            run_owner := NULL;
            SELECT r.account_id, r.closed,
                    CASE WHEN r.budget_cap IS NOT NULL THEN greatest(r.budget_cap - r.spent, 0) END
                INTO run_owner, run_closed, run_left
                FROM runs r WHERE r.run_id = cur_run;
        END IF;
        IF run_owner IS DISTINCT FROM p_account[k] OR account_left IS NULL THEN
            v_outcome[k] := 'no_run';
        ELSIF run_closed THEN
            v_outcome[k] := 'closed';
        ELSIF p_amount[k] < 0 OR p_amount[k] > account_left THEN
            v_outcome[k] := 'account_budget'; v_remaining[k] := account_left;
        ELSIF run_left IS NOT NULL AND p_amount[k] > run_left THEN
            v_outcome[k] := 'run_budget'; v_remaining[k] := run_left;
        ELSE
            v_accepted := v_accepted || k;
            account_left := account_left - p_amount[k];
            run_left := run_left - p_amount[k];
        END IF;
    END LOOP;
    -- One insert for the accepted charges. A key another transaction committed meanwhile inserts
    -- nothing (the insert waits for that transaction, then skips the row).
    FOR prior IN
        WITH src AS (SELECT j FROM unnest(v_accepted) AS j),
        ins AS (
            INSERT INTO charges AS c (run_id, account_id, kind, count, unit_price, amount,
                    idempotency_key, payload_hash, created_at_ms, response)
            SELECT p_run[j], p_account[j], p_kind[j], p_count[j], p_price[j], p_amount[j],
                    p_key[j], p_hash[j], p_at[j], p_response[j]
            FROM src ORDER BY j
            ON CONFLICT ON CONSTRAINT charges_account_id_idempotency_key_key DO NOTHING
            RETURNING c.account_id AS a, c.idempotency_key AS k, c.entry_id AS id)
        SELECT src.j, ins.id FROM ins
        JOIN src ON p_account[src.j] = ins.a AND p_key[src.j] = ins.k
    LOOP
        v_outcome[prior.j] := 'charged'; v_entry[prior.j] := prior.id;
        v_amount[prior.j] := p_amount[prior.j];
        v_inserted := v_inserted || prior.j;
    END LOOP;
    -- Accepted but not inserted (raced), and the repeats: answered from the row that stands.
    FOR k IN SELECT x FROM unnest(v_accepted || v_later) AS x LOOP
        CONTINUE WHEN v_outcome[k] IS NOT NULL AND v_outcome[k] <> 'later';
        SELECT c.payload_hash AS h, c.response AS r, c.amount AS a INTO prior
            FROM charges c WHERE c.account_id = p_account[k] AND c.idempotency_key = p_key[k];
        IF NOT FOUND THEN
            -- The first of a repeated key was refused: the repeat is refused alike.
            v_outcome[k] := NULL;
            FOR prior IN
                SELECT u.ord AS j FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, kk, ord)
                WHERE u.a = p_account[k] AND u.kk = p_key[k] ORDER BY u.ord LIMIT 1
            LOOP
                v_outcome[k] := v_outcome[prior.j]; v_remaining[k] := v_remaining[prior.j];
            END LOOP;
        ELSIF prior.h = p_hash[k] THEN
            v_outcome[k] := 'replayed';
            v_hash[k] := prior.h; v_response[k] := prior.r; v_amount[k] := prior.a;
        ELSE
            v_outcome[k] := 'mismatch';
        END IF;
    END LOOP;
    -- The group's spending, one row write per account and per run.
    UPDATE accounts a SET spent = a.spent + s.total
        FROM (SELECT p_account[j] AS id, sum(p_amount[j]) AS total
              FROM unnest(v_inserted) AS j GROUP BY 1) s
        WHERE a.account_id = s.id;
    UPDATE runs r SET spent = r.spent + s.total
        FROM (SELECT p_run[j] AS id, sum(p_amount[j]) AS total
              FROM unnest(v_inserted) AS j GROUP BY 1) s
        WHERE r.run_id = s.id;
    FOR k IN 1..n LOOP
        i := k - 1; outcome := v_outcome[k]; entry_id := v_entry[k]; amount := v_amount[k];
        remaining := v_remaining[k]; payload_hash := v_hash[k]; response := v_response[k];
        RETURN NEXT;
    END LOOP;
END;
$$;
