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
-- charge (i is its 0-based index). Each charge, exactly as the SQLite ledger's:
--   1. a key charged before replays ('replayed', with the first charge's record) or is refused
--      ('mismatch') when its payload differs;
--   2. the account row, then the run row, are locked (FOR NO KEY UPDATE, which foreign-key checks
--      of concurrent inserts do not wait for); the caller sorts a group by (account, run), so all
--      groups take locks in one global order and cannot deadlock;
--   3. an unknown run or one of another account ('no_run'), a closed run ('closed'), a charge above
--      what the account ('account_budget') or the run cap ('run_budget') leaves is refused, with
--      what is left in `remaining`; p_amount < 0 means "more than any budget";
--   4. the charge is inserted; if another transaction committed the same key meanwhile, the insert
--      does nothing and step 1's answer is given instead; otherwise both balances grow.
-- The key's claim (key_claims) is released whatever the outcome.
-- Refusals write nothing, so a refused charge never aborts the group.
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
    prior record;
    v_budget bigint;
    v_account_spent bigint;
    v_owner text;
    v_closed boolean;
    v_cap bigint;
    v_run_spent bigint;
    v_id bigint;
BEGIN
    FOR k IN 1..n LOOP
        i := k - 1;
        outcome := NULL; entry_id := NULL; amount := NULL; remaining := NULL;
        payload_hash := NULL; response := NULL;
        -- Whatever the outcome, the key is no longer in flight once its charge is decided.
        DELETE FROM key_claims kc
            WHERE kc.account_id = p_account[k] AND kc.idempotency_key = p_key[k];
        SELECT c.payload_hash AS h, c.response AS r, c.amount AS a INTO prior
            FROM charges c WHERE c.account_id = p_account[k] AND c.idempotency_key = p_key[k];
        IF FOUND THEN
            IF prior.h = p_hash[k] THEN
                outcome := 'replayed'; payload_hash := prior.h; response := prior.r;
                amount := prior.a;
            ELSE
                outcome := 'mismatch';
            END IF;
            RETURN NEXT;
            CONTINUE;
        END IF;
        SELECT a.budget, a.spent INTO v_budget, v_account_spent
            FROM accounts a WHERE a.account_id = p_account[k] FOR NO KEY UPDATE;
        SELECT r.account_id, r.closed, r.budget_cap, r.spent
            INTO v_owner, v_closed, v_cap, v_run_spent
            FROM runs r WHERE r.run_id = p_run[k] FOR NO KEY UPDATE;
        IF NOT FOUND OR v_owner IS DISTINCT FROM p_account[k] OR v_budget IS NULL THEN
            outcome := 'no_run';
        ELSIF v_closed THEN
            outcome := 'closed';
        ELSIF p_amount[k] < 0 OR p_amount[k] > v_budget - v_account_spent THEN
            outcome := 'account_budget'; remaining := v_budget - v_account_spent;
        ELSIF v_cap IS NOT NULL AND p_amount[k] > greatest(v_cap - v_run_spent, 0) THEN
            outcome := 'run_budget'; remaining := greatest(v_cap - v_run_spent, 0);
        END IF;
        IF outcome IS NOT NULL THEN
            RETURN NEXT;
            CONTINUE;
        END IF;
        v_id := NULL;
        INSERT INTO charges AS c (run_id, account_id, kind, count, unit_price, amount,
                idempotency_key, payload_hash, created_at_ms, response)
            VALUES (p_run[k], p_account[k], p_kind[k], p_count[k], p_price[k], p_amount[k],
                p_key[k], p_hash[k], p_at[k], p_response[k])
            ON CONFLICT ON CONSTRAINT charges_account_id_idempotency_key_key DO NOTHING
            RETURNING c.entry_id INTO v_id;
        IF v_id IS NULL THEN
            SELECT c.payload_hash AS h, c.response AS r, c.amount AS a INTO prior
                FROM charges c WHERE c.account_id = p_account[k] AND c.idempotency_key = p_key[k];
            IF prior.h = p_hash[k] THEN
                outcome := 'replayed'; payload_hash := prior.h; response := prior.r;
                amount := prior.a;
            ELSE
                outcome := 'mismatch';
            END IF;
            RETURN NEXT;
            CONTINUE;
        END IF;
        UPDATE accounts SET spent = spent + p_amount[k] WHERE account_id = p_account[k];
        UPDATE runs SET spent = spent + p_amount[k] WHERE run_id = p_run[k];
        outcome := 'charged'; entry_id := v_id; amount := p_amount[k];
        RETURN NEXT;
    END LOOP;
END;
$$;
